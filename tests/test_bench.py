"""mjxdart.runs.bench and `mjxdart bench`: the baseline does the throw's work, batches stop where memory ends,
bad options name the field. The full MJX measurement compiles a throw program (~35 s on the CPU): slow."""

from __future__ import annotations

import csv
import json
import os

import jax
import mujoco
import numpy as np
import pytest
from mujoco import rollout as mj_rollout

from mjxdart import cli
from mjxdart.physics import kinematics, rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import trajectory
from mjxdart.runs import bench


@pytest.fixture(scope="module")
def reference_work(scene):
    return bench.reference_work(scene, kinematics.chain_from_scene(scene))


def test_baseline_rollout_is_the_throw(scene, reference_work):
    """mujoco.rollout from bench.initial_state with the work's commands equals a plain mj_step loop (the
    independent reference), and that loop is the throw: the arm reaches the planned release state."""
    w, m = reference_work, scene.mj_model
    n = len(w.ctrl)
    state = bench.initial_state(m, w.qpos0)
    states, _ = mj_rollout.rollout(m, mujoco.MjData(m), state[None], w.ctrl[None])
    d = mujoco.MjData(m)
    d.qpos[:] = w.qpos0
    mujoco.mj_forward(m, d)
    qpos = np.empty((n, m.nq))
    for t in range(n):
        d.ctrl[:] = w.ctrl[t]
        mujoco.mj_step(m, d)
        qpos[t] = d.qpos
    # rollout's state rows are [time, qpos, qvel, ...] after each step
    np.testing.assert_allclose(states[0, :, 1 : 1 + m.nq], qpos, atol=1e-9)
    plan = trajectory.make_plan(w.params, w.cfg.trajectory, chain=kinematics.chain_from_scene(scene))
    k = int(round(float(plan.release_time) / m.opt.timestep))
    arm = np.asarray(scene.index.arm_qpos)
    err = np.abs(qpos[k - 1, arm] - np.asarray(w.params.q_release))
    print(f"arm at the planned release, C MuJoCo: max |q - q_release| = {err.max() * 1e3:.2f} mrad")
    assert err.max() < 0.02
    assert n == bench.REFERENCE_STEPS and w.ctrl.shape == (n, m.nu)


def test_baseline_times_are_each_repeat_and_the_seconds_their_median(scene, reference_work, monkeypatch):
    """c_mujoco_times gives one time per repeat (the row's best baseline is their min), c_mujoco_seconds
    their median: timed with a fake clock so the repeats differ by a known amount."""
    w = reference_work
    ticks = iter([0.0, 3.0, 10.0, 11.0, 20.0, 22.0])  # repeats of 3 s, 1 s and 2 s
    monkeypatch.setattr(bench.time, "perf_counter", lambda: next(ticks))
    assert bench.c_mujoco_times(scene, w.ctrl[:5], w.qpos0, 2, 3, threads=1) == [3.0, 1.0, 2.0]
    ticks = iter([0.0, 3.0, 10.0, 11.0, 20.0, 22.0])
    assert bench.c_mujoco_seconds(scene, w.ctrl[:5], w.qpos0, 2, 3, threads=1) == 2.0


def test_the_baseline_watch_runs_two_segments_and_sums_their_times(scene, reference_work, monkeypatch):
    """c_mujoco_times with watch=(row, n): the rows before `row` at `substeps`, the rest at n physics
    steps per row from where the first segment ended (RolloutConfig.watch_substeps); a repeat's time
    is the two segments' sum (fake clock: segment 1 takes 3 and 1 s, segment 2 5 and 2 s)."""
    w = reference_work
    ticks = iter([0.0, 3.0, 10.0, 11.0, 20.0, 25.0, 30.0, 32.0])
    monkeypatch.setattr(bench.time, "perf_counter", lambda: next(ticks))
    assert bench.c_mujoco_times(scene, w.ctrl[:6], w.qpos0, 2, 2, threads=1, substeps=2, watch=(4, 1)) == [8.0, 3.0]
    calls = []
    real = bench.mj_rollout.rollout
    monkeypatch.setattr(bench.mj_rollout, "rollout", lambda m, *a, **k: calls.append((m.opt.timestep, k["control"].shape)) or real(m, *a, **k))
    monkeypatch.setattr(bench.time, "perf_counter", lambda: 0.0)
    bench.c_mujoco_times(scene, w.ctrl[:6], w.qpos0, 2, 1, threads=1, substeps=2, watch=(4, 1))
    # per segment: the warm-up (2 lanes), the timed run; then the untimed run that hands on the states
    assert [(round(dt * 1e4), shape[1]) for dt, shape in calls] == [(5, 8), (5, 8), (5, 8), (10, 2), (10, 2)]


def test_lanes_perturb_each_release_velocity(reference_work):
    pb, bb = bench.lanes(reference_work, 64, jax.random.PRNGKey(3))
    ratio = np.asarray(pb.v_release) / np.asarray(reference_work.params.v_release)
    assert ratio.shape == (64, 7) and len({tuple(r) for r in np.round(ratio, 6)}) == 64
    assert 0.005 < ratio.std() < 0.015 and abs(ratio.mean() - 1.0) < 0.005
    np.testing.assert_array_equal(np.asarray(pb.q_release), np.broadcast_to(reference_work.params.q_release, (64, 7)))
    assert np.asarray(bb.centre).shape[0] == 64


class _FakeBench:
    """measure() that runs out of device memory above `fits` lanes (the XLA message's wording)."""

    def __init__(self, fits: int, error: str = "RESOURCE_EXHAUSTED: Out of memory while trying to allocate"):
        self.fits, self.error, self.calls = fits, error, []

    def measure(self, batch, key, repeats, baseline_batch, threads, commit):
        self.calls.append(batch)
        if batch > self.fits:
            raise RuntimeError(self.error)
        return dict(batch=batch, throws_per_s=float(batch), full_scene_steps=10, c_mujoco_throws_per_s=1.0,
                    c_mujoco_threads=2, ratio_vs_c_mujoco=float(batch))  # fmt: skip


def test_run_ascends_and_stops_at_the_first_batch_that_does_not_fit():
    fake, saved, lines = _FakeBench(fits=1024), [], []
    rows = bench.run(fake, [4096, 256, 1024, 256, 16384], jax.random.PRNGKey(0), on_row=saved.append, log=lines.append)
    assert fake.calls == [256, 1024, 4096]  # 16384 never tried
    assert [r["batch"] for r in rows] == [256, 1024] and saved == rows
    assert any("4096 does not fit" in s for s in lines)
    with pytest.raises(RuntimeError, match="something else"):  # other errors are not swallowed
        bench.run(_FakeBench(fits=0, error="something else"), [8], jax.random.PRNGKey(0), log=lines.append)


def test_measure_rejects_a_batch_out_of_range(scene, reference_work):
    with pytest.raises(ValueError, match="batch: 0 is outside"):
        bench.Bench(scene, kinematics.chain_from_scene(scene), reference_work).measure(0, jax.random.PRNGKey(0))


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--batches", "0"], "--batches"),
        (["--batches", "8", "--repeats", "0"], "--repeats"),
        (["--threads", "0"], "--threads"),
        (["--baseline-batch", "-3"], "--baseline-batch"),
        (["--seed", "-1"], "--seed"),
    ],
)
def test_bench_options_out_of_range_name_the_field(argv, field, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["bench", *argv])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert field in err and "Traceback" not in err


def test_bench_bad_plan_and_out_are_user_errors(tmp_path, capsys):
    bad = tmp_path / "plan.json"
    bad.write_text("{not json")
    assert cli.main(["bench", "--plan", str(bad), "--out", str(tmp_path / "o")]) == 2
    f = tmp_path / "file"
    f.write_text("x")
    assert cli.main(["bench", "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "Traceback" not in err


@pytest.mark.slow
def test_bench_cli_measures_a_small_batch(tmp_path):
    """The whole command on the CPU: a row per batch in bench.csv (appended across runs) and bench.json."""
    out = tmp_path / "b"
    assert cli.main(["bench", "--batches", "2", "--repeats", "1", "--threads", "1", "--out", str(out), "--json"]) == 0
    assert cli.main(["bench", "--batches", "3", "--repeats", "1", "--threads", "1", "--out", str(out), "--json"]) == 0
    rows = list(csv.DictReader((out / "bench.csv").open()))
    assert [int(r["batch"]) for r in rows] == [2, 3]
    r = rows[-1]
    assert r["throw"] == "reference" and r["program"] == "stop" and int(r["c_mujoco_threads"]) == 1
    assert 0 < int(r["full_scene_steps"]) <= bench.REFERENCE_STEPS and float(r["valid_fraction"]) == 1.0
    assert float(r["throws_per_s"]) == pytest.approx(3 / float(r["run_s"]), rel=1e-2)
    assert float(r["xla_bytes_per_throw"]) > 0 and float(r["solver_tolerance"]) == pytest.approx(float(scene_mod.load_scene().mj_model.opt.tolerance))
    assert float(r["c_mujoco_best_throws_per_s"]) == float(r["c_mujoco_throws_per_s"])  # one repeat: best = median
    assert float(r["ratio_vs_best_c_mujoco"]) == float(r["ratio_vs_c_mujoco"])
    assert r["host_cpu"] == bench.host_cpu()
    # with one thread the baseline and the one-thread baseline are the same 3 throws (noise: 3x)
    assert 1 / 3 < float(r["c_mujoco_1thread_throws_per_s"]) / float(r["c_mujoco_throws_per_s"]) < 3.0
    summary = json.loads((out / "bench.json").read_text())
    assert [row["batch"] for row in summary["rows"]] == [3]


@pytest.fixture(scope="module")
def flight_bench(scene, reference_work):
    return bench.FlightBench(scene, kinematics.chain_from_scene(scene), reference_work)


def test_flight_baseline_is_the_free_dart_from_the_release_state(flight_bench, reference_work):
    """The C baseline's free dart starts at each lane's release state and flies ballistically: after
    0.2 s its COM is where p0 + v0 t + g t^2 / 2 puts it (semi-implicit Euler: off by g dt t / 2 = 1 mm)."""
    fb = flight_bench
    pb, _ = bench.lanes(reference_work, 3, jax.random.PRNGKey(0))
    states = fb.release(pb.q_release, pb.v_release)
    init = fb.c_initial_states(states, 3)
    n = 200
    out, _ = mj_rollout.rollout(fb.dart_model, mujoco.MjData(fb.dart_model), init, nstep=n)
    t = n * fb.dart_model.opt.timestep
    g = np.asarray(fb.dart_model.opt.gravity)
    want = np.asarray(states.pos) + np.asarray(states.vel) * t + 0.5 * g * t**2
    got = out[:, -1, 1:4]
    assert np.abs(got - want).max() < 2e-3
    assert np.abs(got - want).max() > 0  # not the closed form itself
    assert fb.steps == int(np.ceil(reference_work.cfg.flight_horizon / reference_work.cfg.flight_dt))


def test_flight_bench_measures_a_batch(flight_bench):
    row = flight_bench.measure(16, jax.random.PRNGKey(1), repeats=1, threads=1)
    assert row["phase"] == "flight" and row["batch"] == 16 and row["flight_steps"] == flight_bench.steps
    assert row["crossed_fraction"] == 1.0  # every perturbed reference dart reaches the board plane
    assert row["throws_per_s"] == pytest.approx(16 / row["run_s"], rel=2e-2)
    assert row["rk4_steps_per_s"] == pytest.approx(row["throws_per_s"] * flight_bench.steps, rel=2e-2)
    assert row["c_mujoco_throws_per_s"] > 0 and row["ratio_vs_c_mujoco"] > 0
    assert row["c_mujoco_best_throws_per_s"] == row["c_mujoco_throws_per_s"]  # one repeat: best = median
    assert row["host_cpu"] == bench.host_cpu() and row["host_cpu"].endswith(f" x{os.cpu_count()}")


def test_flight_baseline_times_each_repeat(flight_bench, reference_work, monkeypatch):
    """FlightBench.c_mujoco_times gives one time per repeat (the row's best baseline is their min),
    timed with a fake clock so the repeats differ by a known amount."""
    pb, _ = bench.lanes(reference_work, 2, jax.random.PRNGKey(0))
    states = flight_bench.release(pb.q_release, pb.v_release)
    ticks = iter([0.0, 3.0, 10.0, 11.0])
    monkeypatch.setattr(bench.time, "perf_counter", lambda: next(ticks))
    assert flight_bench.c_mujoco_times(states, 2, 2, threads=1) == [3.0, 1.0]


def test_straggler_labels_round_trip_and_bad_ones_are_named():
    """throughput.py --stragglers: 'off' and LOCKSTEP[u]/ROUNDS[xK][@MIN_LANES] parse to the policy the
    results row names again; a malformed label is a ValueError naming the allowed form."""
    from mjxdart.runtime.straggler_loop import StragglerPolicy

    assert bench.parse_stragglers("off") is None and bench.stragglers_label(None) == "off"
    assert bench.parse_stragglers("2/16") == StragglerPolicy(lockstep=2, round_share=1 / 16)
    assert bench.stragglers_label(StragglerPolicy()) == "2/16"
    assert bench.stragglers_label(bench.parse_stragglers("1/4@64")) == "1/4@64"
    assert bench.parse_stragglers("2u/16x1") == StragglerPolicy(unrolled=True, round_iterations=1)
    assert bench.parse_stragglers("1/4:32x1").round_lanes(32768, first=True) == 8192
    for label in ("2u/16", "3/32x2", "1u/8x1@64", "1/4:32x1"):
        assert bench.stragglers_label(bench.parse_stragglers(label)) == label
    for bad in ("2", "x/16", "2/0", "0/16", "2/16@", "2/0.5", "2v/16", "2/16x0", "2/16x", "u/16", "1/:32", "1/0:32"):
        with pytest.raises(ValueError, match=r"LOCKSTEP\[u\]/\[FIRST:\]ROUNDS"):
            bench.parse_stragglers(bad)
    with pytest.raises(ValueError, match="solver_stragglers"):
        rollout.RolloutConfig(solver_stragglers="2/16")
