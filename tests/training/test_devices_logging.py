import pandas as pd
import pytest
import torch

from otter_exp.runtime.device import autocast, resolve_device
from otter_exp.training.csvlog import MetricsCSV


def test_device_auto_and_explicit():
    want = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == want
    assert resolve_device("cpu") == torch.device("cpu")
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="CUDA is not available"):
            resolve_device("cuda")


def test_bf16_autocast_on_cpu():
    lin = torch.nn.Linear(4, 4)
    with autocast(torch.device("cpu"), "bf16"):
        assert lin(torch.randn(2, 4)).dtype == torch.bfloat16
    with autocast(torch.device("cpu"), "fp32"):
        assert lin(torch.randn(2, 4)).dtype == torch.float32
    with pytest.raises(ValueError, match="precision"):
        autocast(torch.device("cpu"), "fp8")


def test_metrics_csv_appends_flushed_rows_and_truncates_on_resume(tmp_path):
    f = tmp_path / "metrics.csv"
    log = MetricsCSV(f)
    for s in (2, 4, 6):
        log.write({"step": s, "loss": 1.0 / s})
        assert len(pd.read_csv(f)) == s // 2  # on disk after every row
    MetricsCSV(f, resume_step=4)  # a resumed run from the step-4 checkpoint logs step 6 again
    assert list(pd.read_csv(f)["step"]) == [2, 4]
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="no 'step' column"):
        MetricsCSV(tmp_path / "bad.csv")
