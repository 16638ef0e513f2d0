"""The paper's experiments (conf/experiment): every grid point composes at both scales, the table rows
mean what they say, and a sweep and the analysis run from a directory outside the repository."""

from __future__ import annotations

import itertools
import os
import re
import subprocess
import sys

import pytest
import yaml

from otter_exp.config import validate
from tests.conftest import CONF, REPO, compose_config

EXPERIMENTS = sorted((CONF / "experiment").glob("*.yaml"))


def grid(path):
    params = yaml.safe_load(path.read_text())["hydra"]["sweeper"]["params"]
    keys = list(params)
    values = [str(params[k]).split(",") for k in keys]
    return [[f"{k}={v}" for k, v in zip(keys, combo)] for combo in itertools.product(*values)]


def test_one_file_per_paper_experiment():
    names = {p.stem for p in EXPERIMENTS}
    assert {"single_primitive", "multi_primitive", "encoder_scaling", "extra_ablations"} <= names


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.stem)
def test_experiment_grid_composes(path):
    points = grid(path)
    assert len(points) >= 3
    seen = set()
    for scale in ("cpu", "paper"):
        for point in points:
            cfg = compose_config([f"+experiment={path.stem}", *point, f"scale={scale}"])
            validate(cfg)
            assert str(cfg.out_root).startswith("runs/sweeps/")
            seen.add((scale, cfg.variant, cfg.encoder.name, cfg.seed))
    assert len(seen) == 2 * len(points), "grid points collapse onto the same run"


def test_variant_rows_change_the_model():
    large = compose_config(["+experiment=single_primitive", "variant=otter_l"])
    pre = compose_config(["+experiment=single_primitive", "variant=otter_pre"])
    paper = compose_config(["+experiment=encoder_scaling", "variant=otter", "scale=paper", "encoder=vitb16"])
    assert large.policy.name == "large" and large.ablation.name == "otter"
    assert pre.pretrain_data.name == "pretrain" and pre.pretrain_data.mixture[0].suite == "pretrain_mix"
    assert large.pretrain_data is None
    assert paper.train.steps == 40000 and paper.encoder.model == "ViT-B-16"


def test_cpu_and_paper_tables_keep_their_rows():
    """OTTER-L is large_narrow in the CPU-scale experiments and the paper's large in the paper-scale ones."""
    for name, policies in (("single_primitive", ("base_narrow", "large_narrow")),
                           ("single_primitive_paper", ("base", "large")),
                           ("multi_primitive", ("base_narrow", "large_narrow")),
                           ("multi_primitive_paper", ("base", "large"))):
        rows = {p[0].split("=")[1] for p in grid(CONF / "experiment" / f"{name}.yaml")}
        large_row = "otter_l_narrow" if "narrow" in policies[1] else "otter_l"
        assert large_row in rows, name
        otter = compose_config([f"+experiment={name}", "variant=otter"])
        large = compose_config([f"+experiment={name}", f"variant={large_row}"])
        assert (otter.policy.name, large.policy.name) == policies, name
        assert large.variant == "otter_l" and otter.policy.context == (12 if "paper" in name else 4)
    # A scale named on the command line still wins over the experiment's.
    assert compose_config(["+experiment=single_primitive_paper", "scale=cpu"]).train.name == "cpu"


def _outside(tmp_path, *args):
    """Run a module as an installed user would: from a folder outside the repository, without
    PYTHONPATH, so that only the installed packages and their own config search path are found."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["OMP_NUM_THREADS"] = "1"
    p = subprocess.run([sys.executable, *args], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    return p


def test_experiment_runs_from_outside_the_repository(tmp_path):
    """A narrowed sweep of the single-primitive experiment (the summary stage keeps it cheap): both rows
    compose from the package's config, run, and differ in size as OTTER and OTTER-L do."""
    assert not tmp_path.is_relative_to(REPO)
    p = _outside(tmp_path, "-m", "otter_exp", "-m", "+experiment=single_primitive",
                 "variant=otter,otter_l_narrow", "seed=0", "stage=summary")
    found = [int(x) for x in re.findall(r"trainable_params=(\d+)", p.stdout)]
    assert re.findall(r"OTTER policy=(\w+)", p.stdout) == ["base_narrow", "large_narrow"]
    assert len(found) == 2 and found[0] < found[1]
    assert (tmp_path / "runs" / "sweeps" / "single_primitive" / "multirun").is_dir()  # relative to cwd


def test_analysis_tables_run_from_outside_the_repository(tmp_path):
    assert not tmp_path.is_relative_to(REPO)
    p = _outside(tmp_path, "-m", "analysis.tables", str(REPO / "results" / "single_primitive"),
                 "--out", str(tmp_path / "tables"))
    assert "OTTER-L" in p.stdout
    assert (tmp_path / "tables" / "table.md").is_file() and (tmp_path / "tables" / "table.tex").is_file()


SWEEPS = sorted((REPO / "sweeps").glob("*.sh"))


def test_every_experiment_has_a_sweep_script_that_runs_it_and_its_analysis():
    assert {p.stem for p in SWEEPS} == {p.stem for p in EXPERIMENTS}
    for script in SWEEPS:
        text = script.read_text()
        assert f"python -m otter_exp -m +experiment={script.stem} \"$@\"" in text, script.name
        out_root = yaml.safe_load((CONF / "experiment" / f"{script.stem}.yaml").read_text())["out_root"]
        assert f"out={out_root}\n" in text, script.name  # the analysis reads where the sweep writes
        analysis = re.findall(r"python -m (analysis\.\w+) \"\$out\"", text)
        assert len(analysis) == 1 and (REPO / (analysis[0].replace(".", "/") + ".py")).is_file(), script.name


def test_a_sweep_script_passes_its_arguments_and_follows_out_root(tmp_path):
    """The script with `python` stubbed by a recorder: the grid overrides reach the sweep and an
    out_root override reaches the analysis."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    log = tmp_path / "calls.txt"
    (bin_dir / "python").write_text(f'#!/usr/bin/env bash\necho "$*" >> {log}\n')
    (bin_dir / "python").chmod(0o755)
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}"}
    p = subprocess.run(["bash", str(REPO / "sweeps" / "single_primitive.sh"), "variant=otter,dfp",
                        "out_root=elsewhere/sp"], env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    calls = log.read_text().splitlines()
    assert calls == ["-m otter_exp -m +experiment=single_primitive variant=otter,dfp out_root=elsewhere/sp",
                     "-m analysis.tables elsewhere/sp"]


def _stub_python(tmp_path, crashes: int, code: str = "kill -SEGV $$"):
    """A `python` on PATH that records its arguments and dies (``code``) on its first ``crashes``
    sweep calls; the analysis call always succeeds."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    log, count = tmp_path / "calls.txt", tmp_path / "count"
    (bin_dir / "python").write_text(
        "#!/usr/bin/env bash\n"
        f'echo "$*" >> {log}\n'
        f'case "$*" in *analysis*) exit 0 ;; esac\n'
        f'n=$(cat {count} 2>/dev/null || echo 0); echo $((n + 1)) > {count}\n'
        f'if [ "$n" -lt {crashes} ]; then {code}; fi\n')
    (bin_dir / "python").chmod(0o755)
    return {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "OTTER_SWEEP_RETRIES": "2"}, log


def test_a_sweep_killed_by_a_renderer_crash_is_rerun_and_resumes(tmp_path):
    env, log = _stub_python(tmp_path, crashes=2)
    p = subprocess.run(["bash", str(REPO / "sweeps" / "encoder_scaling.sh"), "seed=0"], env=env,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    calls = log.read_text().splitlines()
    assert calls == ["-m otter_exp -m +experiment=encoder_scaling seed=0"] * 3 + [
        "-m analysis.scaling runs/sweeps/encoder_scaling"]
    assert p.stderr.count("died of signal 11") == 2


def test_a_sweep_that_keeps_crashing_or_fails_otherwise_is_not_rerun_forever(tmp_path):
    env, log = _stub_python(tmp_path, crashes=5)
    p = subprocess.run(["bash", str(REPO / "sweeps" / "encoder_scaling.sh")], env=env, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 139 and "giving up after 2 reruns" in p.stderr
    assert len(log.read_text().splitlines()) == 3  # the first try and two reruns; no analysis
    (tmp_path / "b").mkdir()
    env, log = _stub_python(tmp_path / "b", crashes=1, code="exit 2")
    p = subprocess.run(["bash", str(REPO / "sweeps" / "encoder_scaling.sh")], env=env, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and len(log.read_text().splitlines()) == 1


def test_cpu_tables_keep_the_budget_they_were_measured_at():
    """The single-primitive CPU tables pin 1500 steps (and 200 pick-and-place demos with DART 0.02) and
    the multi-primitive table 3000 steps, while the main job's default is 3000 x 400 with DART 0.04: the
    committed tables' commands reproduce them; the command line still wins."""
    main = compose_config([])
    assert (main.train.steps, main.data.mixture[0].episodes, main.data.dart_noise) == (3000, 400, 0.04)
    for name in ("single_primitive", "encoder_scaling"):
        t = compose_config([f"+experiment={name}", "variant=otter"])
        assert (t.train.steps, t.data.name, t.data.mixture[0].episodes) == (1500, "pnp", 200), name
        assert t.data.dart_noise == 0.02, name
        for key in ("post_success_steps", "cameras"):  # only the demo count and DART scale differ
            assert t.data[key] == main.data[key], (name, key)
    multi = compose_config(["+experiment=multi_primitive", "variant=otter"])
    assert multi.train.steps == 3000 and multi.data.name == "all" and multi.data.dart_noise == 0.0
    assert compose_config(["+experiment=multi_primitive", "train.steps=1500"]).train.steps == 1500
    assert compose_config(["+experiment=single_primitive", "scale=cpu"]).train.steps == 3000
