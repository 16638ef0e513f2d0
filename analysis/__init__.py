"""Analysis scripts: read the runs' CSVs, write tables and figures. Outside the library on purpose."""
