"""The shipped data files work with the face model built on any machine, and say so loudly when not."""
import json
import os
import subprocess
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from crowdgen.checked_npz import load_checked_npz, save_checked_npz
from crowdgen.datacheck import DataWarning
from crowdgen.face import signature as sig_mod
from crowdgen.reconstruct import priors as priors_mod

ROOT = Path(__file__).resolve().parents[1]


def test_the_model_built_here_matches_the_shipped_signature(model):
    assert sig_mod.mismatch(model) == ""
    assert sig_mod.model_id(model) == sig_mod.load_signature().id


def test_noise_in_the_basis_is_accepted_and_a_real_change_is_not(model):
    """A float32 ulp of noise (what another BLAS gives) passes; a flipped or perturbed component fails."""
    ref = sig_mod.load_signature()
    own = sig_mod.compute_signature(model)
    noisy = replace(own, probe_theta=own.probe_theta + 1e-5)
    assert sig_mod.compare(noisy, ref) == ""
    flipped = own.probe_theta.copy()
    flipped[:, 3] *= -1  # an eigenvector with the other sign
    assert "probes differ" in sig_mod.compare(replace(own, probe_theta=flipped), ref)
    other = replace(own, topology="0" * 16)
    assert "topology" in sig_mod.compare(other, ref)


def test_every_shipped_file_is_usable(model):
    from crowdgen.synthesis.api import data_checks

    checks = data_checks(model)
    assert {c.name for c in checks} == {"landmarks", "CG score calibration", "similarity reference",
                                        "impression priors", "default edits", "impression sensitivity"}
    assert [c.message() for c in checks if not c.ok] == []


def _priors_copy(tmp_path, **meta_changes):
    arrays, meta = load_checked_npz(priors_mod.PRIORS_PATH, priors_mod.PRIORS_FORMAT)
    meta.update(meta_changes)
    path = tmp_path / "priors.npz"
    save_checked_npz(path, arrays, meta)
    return path


def test_a_file_built_on_another_model_is_refused_with_file_reason_and_fix(model, tmp_path):
    path = _priors_copy(tmp_path, face_model="hm08-v0-000000-deadbeef")
    check = priors_mod.check_priors(model, path=path)
    assert not check.ok
    assert str(path) in check.message() and "hm08-v0-000000-deadbeef" in check.problem
    assert "reconstruct_omi.py" in check.fix and "Prior-Move" in check.effect
    with pytest.warns(DataWarning, match="impression priors cannot be used"):
        priors_mod.load_priors(path, model=model)


def test_synthesis_with_an_unusable_file_warns_on_stderr_and_records_it(model, tmp_path, monkeypatch, capsys):
    """End to end through the CLI: the problem reaches stderr and face.json, and Prior-Move stays off."""
    from crowdgen.cli.main import main
    from crowdgen.synthesis import api

    bad = _priors_copy(tmp_path, face_model=None)
    monkeypatch.setattr(priors_mod, "PRIORS_PATH", bad)
    monkeypatch.setattr(api, "PRIORS_PATH", bad)
    api.data_checks.cache_clear()
    try:
        with warnings.catch_warnings():
            warnings.resetwarnings()
            code = main(["face", "synth", "--impression", "hostile", "--seed", "3", "--max-iterations", "12",
                         "--quiet", "--out", str(tmp_path / "out")])
    finally:
        api.data_checks.cache_clear()
    err = capsys.readouterr().err
    assert code == 0
    assert f"crowdgen: warning: {bad}: impression priors cannot be used: it records no face-model id" in err
    record = json.loads((tmp_path / "out" / "face.json").read_text())
    assert record["moves"]["prior"] == 0 and record["priors"] != "ok"
    assert [d["name"] for d in record["data_problems"]] == ["impression priors"]


def test_doctor_reports_every_file_usable(capsys):
    from crowdgen.cli.main import main

    assert main(["doctor", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and len(report["checks"]) >= 10


def test_doctor_exits_1_when_a_file_is_unusable(monkeypatch, capsys):
    from crowdgen.cli import doctor
    from crowdgen.datacheck import DataCheck

    monkeypatch.setattr(doctor, "data_checks", lambda m: (DataCheck("default edits", "x.jsonl", False, "broken",
                                                                    "rebuild it"),))
    assert doctor.cmd_doctor(type("A", (), {"json": False})()) == 1
    out = capsys.readouterr().out
    assert "BAD" in out and "problem: broken" in out and "fix:     rebuild it" in out


_COLD_BUILD = """
import json, sys
from crowdgen.face import load_face_model
from crowdgen.synthesis import SynthesisConfig, synthesize
from crowdgen.synthesis.api import data_checks
from crowdgen.face.sampling import random_face
model = load_face_model()
checks = [c.to_dict() for c in data_checks(model)]
result = synthesize(random_face(model, 7), "hostile", seed=7, config=SynthesisConfig(max_iterations=16))
print(json.dumps({"checks": checks, "moves": result.details["moves"], "priors": result.details["priors"],
                  "fingerprint": model.fingerprint(theta_only=True)}))
"""


@pytest.mark.parametrize("threads", ["1", "2"])
def test_a_cold_build_with_any_thread_count_accepts_every_shipped_file(tmp_path, threads):
    """The face model built from scratch under 1 or 2 BLAS threads (whose bytes differ) is the same model."""
    env = {**os.environ, "CROWDGEN_CACHE_DIR": str(tmp_path / "cache"), "OPENBLAS_NUM_THREADS": threads,
           "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
    proc = subprocess.run([sys.executable, "-c", _COLD_BUILD], env=env, capture_output=True, text=True,
                          timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "cannot be used" not in proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert all(c["ok"] for c in out["checks"]), out["checks"]
    assert out["priors"] == "ok" and out["moves"]["prior"] > 0
    assert list((tmp_path / "cache").glob("face_model_*.npz"))  # built from scratch, not borrowed


def test_build_scripts_record_the_model_id_and_refuse_a_model_that_does_not_match(model, monkeypatch):
    from crowdgen.errors import AssetError

    assert sig_mod.require_model_id(model) == sig_mod.load_signature().id
    monkeypatch.setitem(sig_mod._MATCH, model, "its topology differs")
    with pytest.raises(AssetError, match="build_model_signature.py"):
        sig_mod.require_model_id(model)


def test_probe_values_are_finite_and_cover_both_halves_of_theta(model):
    own = sig_mod.compute_signature(model)
    half = model.theta_size // 2
    assert np.isfinite(own.probe_theta).all()
    assert np.abs(own.probe_theta[:, :half]).max() > 0.1 and np.abs(own.probe_theta[:, half:]).max() > 0.1


def test_unreadable_data_files_are_reported_not_raised(model, tmp_path):
    from crowdgen.impression.calibration import check_calibration
    from crowdgen.synthesis.edits import check_edits

    binary = tmp_path / "edits.jsonl"
    binary.write_bytes(b"\xff\xfe\x00junk")
    check = check_edits(model, binary)
    assert not check.ok and "not UTF-8 text" in check.problem and str(binary) in check.message()
    missing = check_calibration(model, str(tmp_path / "none.json"))
    assert not missing.ok and "cannot read the CG score calibration" in missing.problem


def test_a_sensitivity_file_of_another_face_model_is_reported_not_used(model, tmp_path):
    from crowdgen.checked_npz import save_checked_npz
    from crowdgen.synthesis import sensitivity as sens

    arrays, meta = load_checked_npz(sens.SENSITIVITY_PATH, sens.FORMAT)
    path = save_checked_npz(tmp_path / "sensitivity.npz", arrays, dict(meta, face_model="hm08-v0-000000-deadbeef"))
    check = sens.check_sensitivity(model, str(path))
    assert not check.ok and "hm08-v0-000000-deadbeef" in check.problem
    assert "build_impression_sensitivity.py" in check.fix and "Region-Move" in check.effect
