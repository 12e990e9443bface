"""Logs are byte-for-byte what they were: every shipped scenario, and variants over FMI 3.0, Jacobi,
the camera image, noise and delay, against digests taken before the package was reorganised.

A change that is meant to alter logs (a new field, a new topic) updates tests/data/log_digests.json:
run the variants below with `scara-cosim run ... --out X.mcap` and `python tests/logdigest.py X.mcap`.
A change that is not meant to (refactoring, a faster master) must leave every digest as it is.
"""

import json
from pathlib import Path

import pytest

from cosim import cli
from logdigest import digest

DIGESTS = json.loads((Path(__file__).parent / "data" / "log_digests.json").read_text())

# name -> the command-line arguments that made the digest (after `scara-cosim run`)
VARIANTS = {
    "pk-fmi3": ["positioning-kinematic", "--fmi", "3"],
    "tc-jacobi": ["tracking-compensated", "--set", "algorithm=jacobi", "--set", "stop_time=2"],
    "tc-image": ["tracking-compensated", "--set", "log.image_step=0.001", "--set", "stop_time=1"],   # every frame
    "r200-noise": ["realistic-200fps", "--set", "camera.noise_std=0.5", "--set", "camera.delay_frames=2",
                   "--set", "stop_time=3"],
    "tk-fmi3-jac": ["tracking-kinematic", "--fmi", "3", "--set", "algorithm=jacobi", "--set", "stop_time=2"],
}


def test_every_shipped_scenario_and_variant_has_a_digest(paper_logs):
    assert set(DIGESTS) == set(paper_logs) | set(VARIANTS)


@pytest.mark.parametrize("name", sorted(set(DIGESTS) - set(VARIANTS)))
def test_a_shipped_scenario_log_is_unchanged(paper_logs, name):
    sha, n = digest(paper_logs[name].summary.log_path)
    assert (n, sha) == (DIGESTS[name]["messages"], DIGESTS[name]["sha256"])


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_a_variant_log_is_unchanged(fmu_dir, tmp_path, name):
    out = tmp_path / f"{name}.mcap"
    code = cli.main(["run", *VARIANTS[name], "--quiet", "--fmu-dir", str(fmu_dir), "--out", str(out)])
    path = out if out.exists() else out.with_name(out.name + ".partial")
    assert code in (0, 1) and path.exists()
    sha, n = digest(path)
    assert (n, sha) == (DIGESTS[name]["messages"], DIGESTS[name]["sha256"])
