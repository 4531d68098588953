"""Line-of-sight sensing and fused estimates in the closed loop: schema, determinism, defaults,
the recording of occlusions (README "Line-of-sight sensing and fused estimates")."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import run_oavc as oavc
from conftest import scenario_path

from oavc.loop import run
from oavc.outputs import trajectory_digest
from oavc.recording import Frame
from oavc.scenario import load_scenario, parse_scenario, vary

HIDDEN = """
name = "hidden"
duration = 2.0
seed = 0
[arena]
bounds = [0.0, 0.0, 19.0, 4.0]
[obstacles]
circles = [[7.0, 2.0, 0.6]]
[agents]
positions = [[3.0, 3.0], [9.5, 2.0]]
[target]
position = [5.0, 2.0]
behavior = "static"
[sensing]
line_of_sight = true
initial_std = 3.0
"""


def short(name: str, duration: float, **changes):
    return vary(load_scenario(scenario_path(name), duration=duration), changes)


@pytest.mark.parametrize(
    ("line", "key"),
    [
        ('mode = "gossip"', "sensing.mode"),
        ("target_range = -1.0", "sensing.target_range"),
        ("fusion_range = 0.0", "sensing.fusion_range"),
        ("noise_growth = nan", "sensing.noise_growth"),
        ('line_of_sight = "yes"', "sensing.line_of_sight"),
    ],
)
def test_bad_sensing_keys_exit_2_naming_the_key(tmp_path, line, key):
    text = scenario_path("static_target").read_text().replace("[sensing]", f"[sensing]\n{line}")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    proc = oavc("run", str(path), "--out", str(tmp_path / "out"), "--no-record")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert f"{path}: {key}:" in lines[0], lines[0]


def test_defaults_fly_byte_identically():
    """The new keys at their defaults, written out, fly the run of the file without them."""
    base = load_scenario(scenario_path("paper_moving_target"), duration=1.5)
    explicit = vary(
        base,
        {
            "sensing.mode": "shared",
            "sensing.line_of_sight": False,
            "sensing.noise_growth": 0.0,
        },
    )
    a, b = run(base), run(explicit)
    assert trajectory_digest(a.trajectory) == trajectory_digest(b.trajectory)
    assert a.summary.target_visible_fraction is None
    assert a.summary.mean_estimate_error == b.summary.mean_estimate_error


def test_fused_line_of_sight_run_is_safe_and_deterministic():
    """occluded_forest (line of sight, 6 m range, noise growth, fused over the radio link), with
    the range raised so some drones see the target and some do not."""
    scenario = short("occluded_forest", 3.0, **{"seed": 3, "sensing.target_range": 30.0})
    assert scenario.sensing.mode == "fused" and scenario.communication.model == "radio"
    first, second = run(scenario), run(scenario)
    assert first.summary.status.value == "ok" and first.summary.contacts == 0
    assert trajectory_digest(first.trajectory) == trajectory_digest(second.trajectory)
    assert 0.0 < first.summary.target_visible_fraction < 1.0  # pillars hid the target sometimes
    per_agent = first.summary.estimate_error_by_agent
    assert len(per_agent) == scenario.n_agents
    assert first.summary.mean_estimate_error == pytest.approx(np.mean(per_agent))
    # the per-agent filters alone differ from the fused ones on the same measurements
    alone = run(vary(scenario, {"sensing.mode": "per-agent"}))
    assert alone.summary.estimate_error_by_agent != per_agent


def test_occlusion_loses_the_measurement_and_fusion_spreads_the_estimate():
    """Ideal link, target behind a pillar for agent 1 only: in per-agent mode agent 1 (which
    stays at its prior, the arena centre, in the pillar's shadow) never measures and its filter
    never leaves the prior; fused, it follows agent 0's estimate."""
    text = HIDDEN

    base = parse_scenario(text)
    errors = {}
    for mode in ("per-agent", "fused"):
        result = run(vary(base, {"sensing.mode": mode}))
        assert result.summary.contacts == 0
        errors[mode] = result.summary.estimate_error_by_agent
        if mode == "per-agent":
            assert result.summary.target_visible_fraction == pytest.approx(0.5)
    # agent 1: the prior's 4.5 m from the target alone, far less fused
    assert errors["per-agent"][1] > 4.0
    assert errors["fused"][1] < 1.5
    assert errors["fused"][0] < 0.5 and errors["per-agent"][0] < 0.5


def test_a_measurement_fault_and_the_occlusion_both_mask():
    """A target dropout of agent 0 (which sees the target) and the pillar hiding it from agent 1:
    nobody measures, both filters stay at the prior."""
    text = HIDDEN + "[faults.target_dropout]\nintervals = [[0.0, 10.0]]\nagents = [0]\n"

    result = run(vary(parse_scenario(text), {"sensing.mode": "per-agent"}))
    assert min(result.summary.estimate_error_by_agent) > 4.0


def test_sight_segments_are_recorded_by_visibility(tmp_path):
    from rerun.chunk import RrdReader

    from oavc.inspect_rrd import inspect
    from oavc.rerun_recorder import RerunRecorder

    n = 3
    positions = np.column_stack([np.arange(n, dtype=float), np.zeros(n), np.ones(n)])
    masks = [np.array([True, False, True]), np.array([False, False, False]), None]
    path = tmp_path / "sight.rrd"
    recorder = RerunRecorder(path)
    recorder.begin(
        {"scenario": "s", "seed": 0, "planner": "oavc"}, np.zeros((0, 3)), (0, 0, 9, 9), 1.0
    )
    for k, mask in enumerate(masks):
        recorder.frame(
            Frame(
                time=0.1 * k,
                positions=positions,
                quaternions=np.tile([1.0, 0, 0, 0], (n, 1)),
                target=np.array([4.0, 5.0]),
                estimate_mean=np.array([4.0, 5.0]),
                estimate_cov=np.eye(2),
                sight=mask,
            )
        )
    recorder.end({"status": "ok"})
    entities = inspect(path)["entities"]
    for name in ("visible", "occluded"):
        assert entities[f"/world/sight/{name}"]["frames"] == 2  # the frames with a mask
    counts = {}
    for name in ("visible", "occluded"):
        strips = []
        for chunk in RrdReader(path).stream().filter(content=f"/world/sight/{name}").to_chunks():
            if chunk.is_static:
                continue
            batch = chunk.to_record_batch()
            strips.extend(
                row["LineStrips3D:strips"]
                for row in batch.select(["LineStrips3D:strips"]).to_pylist()
            )
        counts[name] = [len(s) for s in strips]
        for frame_strips in strips:
            for strip in frame_strips:  # drone -> target
                assert np.allclose(strip[1][:2], [4.0, 5.0], atol=1e-5)
    assert counts == {"visible": [2, 0], "occluded": [1, 3]}


def test_measurements_of_unequal_noise_are_fused_by_their_information():
    """Shared mode with per-measurement stds equals one Kalman update per measurement with its
    own R (the information-weighted mean is exact for a common H); per-agent mode uses each R."""
    from filterpy.kalman import KalmanFilter

    from oavc.estimation import TargetEstimator

    z = np.array([[1.0, 2.0], [1.3, 1.8], [0.7, 2.4]])
    std = np.array([0.1, 0.3, 0.5])
    shared = TargetEstimator(3, np.zeros(2), 0.1, 0.5, 3.0, gate=None)
    shared.update(z, noise_std=std)
    reference = KalmanFilter(dim_x=4, dim_z=2)
    reference.x = np.zeros(4)
    reference.P = np.diag([9.0, 9.0, 1.0, 1.0])
    reference.H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    for zi, si in zip(z, std, strict=True):
        reference.update(zi, R=si**2 * np.eye(2))
    x, P = shared.states()
    np.testing.assert_allclose(x[0], reference.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(P[0], reference.P, rtol=1e-9, atol=1e-12)
    alone = TargetEstimator(3, np.zeros(2), 0.1, 0.5, 3.0, mode="per-agent", gate=None)
    alone.update(z, noise_std=std)
    _, covs = alone.densities()
    expected = 9.0 * std**2 / (9.0 + std**2)  # the posterior variance of each agent's x
    np.testing.assert_allclose(covs[:, 0, 0], expected, rtol=1e-9)
