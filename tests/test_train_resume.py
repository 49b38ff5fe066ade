"""Resuming a training from damaged or hostile state: no code runs, damaged checkpoints are
skipped for the newest intact one, wall time adds up, and empty or missing runs are named."""

import base64
import json
import pickle
import shutil
import warnings
import zipfile

import numpy as np
import pytest
from click.testing import CliRunner

from mixedplatoon.cli import main
from mixedplatoon.env.leaders import synthetic_profiles
from mixedplatoon.train.checkpoint import TENSOR_FILES
from mixedplatoon.train.presets import DEFAULT
from mixedplatoon.train.trainer import ResumeError, TrainingInterrupted, train_module

LEADERS = synthetic_profiles(6, 300, seed=3)
TINY = DEFAULT.override(n_envs=4, n_steps=32, batch_size=64, n_epochs=2, episode_steps=80,
                        norm_obs=True)  # 128 steps per update
BUDGET = 128 * 5
RUN = dict(leaders=LEADERS, timesteps=BUDGET, seed=4, progress=False, plot=False)


def _weights(out):
    from safetensors.numpy import load_file

    return load_file(str(out / "module.safetensors"))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Weights of the uninterrupted run."""
    out = tmp_path_factory.mktemp("full")
    train_module(2, out, TINY, **RUN)
    return _weights(out)


def _interrupted(out, updates=3):
    """A run stopped right after its checkpoint of update ``updates`` (two kept)."""
    with pytest.raises(TrainingInterrupted):
        train_module(2, out, TINY, checkpoint_every=1, stop_after_updates=updates, **RUN)
    root = out / "checkpoints"
    names = sorted(p.name for p in root.glob("step-*"))
    assert names == [f"step-{128 * (updates - 1):012d}", f"step-{128 * updates:012d}"]
    return root, names


def _same(a, b):
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_checkpoints_hold_tensors_and_json_only(tmp_path):
    root, names = _interrupted(tmp_path / "r", updates=2)
    for n in names:
        assert sorted(p.name for p in (root / n).iterdir()) == sorted(
            (*TENSOR_FILES, "meta.json"))
        for f in TENSOR_FILES:  # safetensors: an 8-byte header length, then a JSON header
            raw = (root / n / f).read_bytes()
            assert raw[8:9] == b"{" and not raw.startswith(b"\x80")  # no pickle opcode


class _Payload:
    """A pickle that creates ``marker`` when it is loaded."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        import os

        return (os.system, (f"touch '{self.marker}'",))


def test_tampered_checkpoint_never_runs_code(tmp_path):
    out = tmp_path / "r"
    root, names = _interrupted(out, updates=2)
    marker = tmp_path / "MARKER"
    bomb = pickle.dumps(_Payload(marker))
    # 1. an SB3 model.zip as older versions wrote it, with a pickled lr_schedule
    legacy = root / "step-999999999999"
    legacy.mkdir()
    data = {"lr_schedule": {":type:": "<class 'function'>",
                            ":serialized:": base64.b64encode(bomb).decode()}}
    with zipfile.ZipFile(legacy / "model.zip", "w") as z:
        z.writestr("data", json.dumps(data))
    (legacy / "meta.json").write_text(json.dumps({"iteration": 9, "csv_rows": 0}))
    for n in names:
        shutil.rmtree(root / n)
    (root / "LATEST").write_text(legacy.name + "\n")
    with pytest.raises(ResumeError, match="older version"):
        train_module(2, out, TINY, resume=True, **RUN)
    assert not marker.exists()
    # 2. a pickle in place of the policy tensors, with meta.json rewritten to match it
    root, names = _interrupted(tmp_path / "s", updates=2)
    ck = root / names[-1]
    (ck / "policy.safetensors").write_bytes(bomb)
    meta = json.loads((ck / "meta.json").read_text())
    import hashlib

    meta["files"]["policy.safetensors"] = {"bytes": len(bomb),
                                           "sha256": hashlib.sha256(bomb).hexdigest()}
    (ck / "meta.json").write_text(json.dumps(meta))
    shutil.rmtree(root / names[0])
    with pytest.raises(ResumeError, match="does not fit"):
        train_module(2, tmp_path / "s", TINY, resume=True, **RUN)
    assert not marker.exists()


def test_truncated_latest_falls_back_to_the_previous_checkpoint(tmp_path, reference, capsys):
    out = tmp_path / "r"
    root, names = _interrupted(out)
    f = root / names[-1] / "policy.safetensors"
    f.write_bytes(f.read_bytes()[:100])  # a kill in the middle of a copy
    res = train_module(2, out, TINY, resume=True, **RUN)
    assert any(names[-1] in n and "skipped" in n for n in res.notes), res.notes
    assert any(f"resuming from {names[0]}" in n for n in res.notes), res.notes
    assert "note: " in capsys.readouterr().err
    _same(_weights(out), reference)


def test_wrong_name_in_latest_finds_the_newest_complete_checkpoint(tmp_path, reference):
    out = tmp_path / "r"
    root, names = _interrupted(out)
    (root / "LATEST").write_text("step-000000000042\n")
    shutil.rmtree(root / names[-1] / "meta.json", ignore_errors=True)
    (root / names[-1] / "meta.json").unlink(missing_ok=True)  # the newest is incomplete too
    res = train_module(2, out, TINY, resume=True, **RUN)
    assert any("step-000000000042" in n and "does not exist" in n for n in res.notes)
    assert any(f"resuming from {names[0]}" in n for n in res.notes), res.notes
    _same(_weights(out), reference)
    (root / "LATEST").write_text("step-000000000042\n")
    for p in root.glob("step-*"):
        shutil.rmtree(p)
    with pytest.raises(ResumeError, match="no intact checkpoint"):
        train_module(2, out, TINY, resume=True, **RUN)


def test_wall_time_adds_up_before_and_after_a_resume(tmp_path):
    out = tmp_path / "r"
    root, names = _interrupted(out, updates=2)
    before = json.loads((root / names[-1] / "meta.json").read_text())["wall_s"]
    assert before > 0
    # the killed process had run 1000 s in all (its heartbeat) when it died after the checkpoint
    (root / "WALL").write_text("1000.0\n")
    res = train_module(2, out, TINY, resume=True, **RUN)
    card = json.loads((out / "module.json").read_text())
    assert 1000.0 < card["wall_time_s"] == pytest.approx(res.wall_time_s, abs=0.01)
    assert res.wall_time_s < 1000.0 + 120.0
    rows = (out / "episodes.csv").read_text().splitlines()[1:]
    walls = [float(r.split(",")[-1]) for r in rows]
    assert walls == sorted(walls) and walls[-1] > 1000.0  # rows after the resume continue


def test_zero_episode_run_is_a_note_not_nan(tmp_path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = train_module(1, tmp_path / "z", TINY, leaders=LEADERS, timesteps=128, seed=0,
                           progress=False)
    assert not [w for w in caught if "Empty input" in str(w.message)]
    assert res.episodes == 0 and res.final_reward is None
    assert any("no episode finished in 128 steps" in n for n in res.notes)
    card = json.loads((tmp_path / "z" / "module.json").read_text())
    assert card["final_reward"] is None and card["episodes"] == 0


def test_cli_resume_on_a_missing_folder_is_a_one_line_error(tmp_path):
    missing = tmp_path / "nope"
    r = CliRunner().invoke(main, ["train", "--module", "1", "--resume", "--leaders",
                                  "synthetic", "--out", str(missing)])
    assert r.exit_code == 2, r.output
    assert "does not exist" in r.output and "Traceback" not in r.output
    assert not missing.exists()
    r = CliRunner().invoke(main, ["train", "--module", "1", "--timesteps", "128", "--n-envs",
                                  "4", "--leaders", "synthetic", "--no-progress",
                                  "--out", str(tmp_path / "z")])
    assert r.exit_code == 0, r.output
    assert "nan" not in r.output and "no finished episode" in r.output


def test_resume_before_the_first_checkpoint_starts_over_with_a_note(tmp_path, reference):
    out = tmp_path / "r"
    _interrupted(out, updates=2)
    shutil.rmtree(out / "checkpoints")  # as if killed before its first checkpoint
    (out / "checkpoints").mkdir()
    (out / "checkpoints" / "WALL").write_text("7.5\n")  # ... after 7.5 s of work
    res = train_module(2, out, TINY, resume=True, **RUN)
    assert any("before its first checkpoint" in n for n in res.notes), res.notes
    assert res.wall_time_s > 7.5
    _same(_weights(out), reference)
