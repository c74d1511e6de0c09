"""A robot lost mid-carry: the kernels against NumPy references, the environment (the lost arm pushes
nothing from the loss time on, its base stands, no other robot's observation changes, its fall and contacts end
nothing, the draw is seeded and changes between episodes), the evaluation's report and the CLI's refusals."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import warp as wp

from decplm.errors import DecplmError
from decplm.kernels import robot_loss
from decplm.sim.plm_env import PLMEnv, PLMEnvConfig
from decplm.usd.scene import SceneConfig, write_scene_usd

# ----------------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------------


def release_reference(lost_robot, loss_time, episode_time, slack, arm_actuators, stiffness, damping, base_commands, gain, bias):
    W, R = stiffness.shape[:2]
    lost = (lost_robot[:, None] == np.arange(R)[None]) & (episode_time >= loss_time - slack)[:, None]
    commands = np.where(lost[..., None], 0.0, base_commands)
    gain, bias = gain.copy(), bias.copy()
    for w in range(W):
        for r in range(R):
            for j in range(6):
                a = arm_actuators[r, j]
                kp, kd = (0.0, 0.0) if lost[w, r] else (stiffness[w, r, 12 + j], damping[w, r, 12 + j])
                gain[w, a, 0], bias[w, a, 1], bias[w, a, 2] = kp, -kp, -kd
    return lost.astype(np.int32), commands, gain, bias


@pytest.mark.parametrize("world_count, robot_count", [(1, 2), (5, 4)])
def test_release_matches_reference(device, world_count, robot_count):
    rng = np.random.default_rng(world_count * 10 + robot_count)
    W, R = world_count, robot_count
    actuators = 6 * R + 3  # some actuators (legs) that are no arm's: left as they are
    arm = rng.permutation(actuators)[: 6 * R].reshape(R, 6).astype(np.int32)
    lost_robot = rng.integers(-1, R, W).astype(np.int32)
    loss_time = np.where(lost_robot >= 0, rng.uniform(0.0, 10.0, W), -1.0).astype(np.float32)
    episode_time = np.where(rng.random(W) < 0.5, loss_time - 0.001, loss_time + rng.uniform(0, 2, W)).astype(np.float32)
    stiffness = rng.uniform(20, 200, (W, R, 18)).astype(np.float32)
    damping = rng.uniform(0.5, 5, (W, R, 18)).astype(np.float32)
    commands = rng.uniform(-1, 1, (W, R, 3)).astype(np.float32)
    gain = rng.uniform(-1, 1, (W, actuators, 10)).astype(np.float32)
    bias = rng.uniform(-1, 1, (W, actuators, 10)).astype(np.float32)
    slack = 0.005
    expected = release_reference(lost_robot, loss_time, episode_time, slack, arm, stiffness, damping, commands, gain, bias)
    a = lambda x, dtype=float: wp.array(x, dtype=dtype, device=device)
    out = (wp.zeros((W, R), dtype=wp.int32, device=device), a(commands, wp.vec3), a(gain, robot_loss.actuator_parameters),
           a(bias, robot_loss.actuator_parameters))
    robot_loss.release_lost_robots(
        lost_robot=a(lost_robot, wp.int32), robot_loss_time=a(loss_time), episode_time=a(episode_time), time_slack=slack,
        arm_actuators=a(arm, wp.int32), stiffness=a(stiffness), damping=a(damping), robot_lost=out[0], base_commands=out[1],
        actuator_gain=out[2], actuator_bias=out[3],
    )
    for got, want in zip(out, expected):
        np.testing.assert_array_equal(got.numpy(), want)


def test_zeroing_the_lost_arm_torques_matches_reference(device):
    rng = np.random.default_rng(4)
    robot_lost = (rng.random((4, 3)) < 0.5).astype(np.int32)
    torques = rng.normal(size=(4, 3, 18)).astype(np.float32)
    expected = torques.copy()
    expected[..., 12:] *= 1 - robot_lost[..., None]
    out = wp.array(torques, dtype=float, device=device)
    robot_loss.zero_lost_arm_torques(wp.array(robot_lost, dtype=wp.int32, device=device), out)
    np.testing.assert_array_equal(out.numpy(), expected)


def _draws(device, seed: int, steps: range, W: int = 16, R: int = 4, loss_time=8.0, mask=None):
    lost = wp.full(W, 99, dtype=wp.int32, device=device)
    times = wp.full(W, 99.0, dtype=float, device=device)
    mask = np.ones(W, dtype=np.int32) if mask is None else mask
    draws = []
    for step in steps:
        robot_loss.choose_lost_robots(
            reset_mask=wp.array(mask, dtype=wp.int32, device=device), seed=seed, step_counter=wp.array([step], dtype=wp.int32, device=device),
            loss_times=wp.array(np.broadcast_to(np.float32(loss_time), (W,)).copy(), dtype=float, device=device), robot_count=R,
            lost_robot=lost, robot_loss_time=times,
        )
        draws.append((lost.numpy().copy(), times.numpy().copy()))
    return draws


def test_lost_robots_are_drawn_per_seed_and_reset_and_only_in_resetting_worlds(device):
    first, again, other = _draws(device, 5, range(0, 40, 4)), _draws(device, 5, range(0, 40, 4)), _draws(device, 6, range(0, 40, 4))
    robots = np.stack([lost for lost, _ in first])
    assert robots.min() >= 0 and robots.max() <= 3
    np.testing.assert_array_equal(robots, np.stack([lost for lost, _ in again]))  # the seed replays the draws
    assert not np.array_equal(robots, np.stack([lost for lost, _ in other]))
    assert all(len(np.unique(robots[:, w])) > 1 for w in range(robots.shape[1]))  # each world draws anew per episode
    assert np.bincount(robots.ravel(), minlength=4).min() > 0.1 * robots.size  # every robot is lost now and then
    assert all(np.all(times == 8.0) for _, times in first)
    mask = np.array([1, 0] * 8, dtype=np.int32)
    (lost, times), = _draws(device, 5, range(1), mask=mask)
    assert np.all(lost[1::2] == 99) and np.all(times[1::2] == 99.0) and np.all(lost[::2] < 4)
    (lost, times), = _draws(device, 5, range(1), loss_time=-1.0)
    assert np.all(lost == robot_loss.NO_LOSS) and np.all(times == robot_loss.NO_LOSS)
    # each world its own time: a negative one loses no robot there, the others keep their draws
    (lost, times), = _draws(device, 5, range(1), loss_time=np.array([8.0, -1.0, 3.5, -1.0] * 4))
    assert np.all(lost[1::2] == robot_loss.NO_LOSS) and np.all(times[1::2] == robot_loss.NO_LOSS)
    np.testing.assert_array_equal(times[::2], [8.0, 3.5] * 4)
    np.testing.assert_array_equal(lost[::2], first[0][0][::2])  # a world's draw does not depend on the others' times


# ----------------------------------------------------------------------------------------------------
# environment
# ----------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene_path(tmp_path_factory):
    return write_scene_usd(tmp_path_factory.mktemp("lose") / "box2.usda", SceneConfig(payload="box", robot_count=2))


def make_env(scene_path, **overrides) -> PLMEnv:
    return PLMEnv(scene_path, PLMEnvConfig(**{"world_count": 2, "device": "cpu", "phase": 3, "seed": 7, **overrides}))


LOSS_STEP = 5


def _run_side_by_side(scene_path, steps: int, loss_step: int, capture: bool = True, **overrides):
    """Yield ``(step, lossy, plain)`` after each step of two envs on the same seed and actions, one losing a robot at
    ``loss_step`` (its start time), one losing none; ``capture`` False runs the lossy one's steps eagerly."""
    lossy = make_env(scene_path, robot_loss_time=loss_step * 0.02, capture_graph=capture, **overrides)
    plain = make_env(scene_path, **overrides)
    assert np.all(plain.lost_robot.numpy() == robot_loss.NO_LOSS)
    rng = np.random.default_rng(0)
    for step in range(steps):
        actions = rng.uniform(-0.3, 0.3, (2, 2, 9)).astype(np.float32)
        for env in (lossy, plain):
            env.actions.assign(actions)
            env.step()
        yield step, lossy, plain


@pytest.mark.parametrize("capture", [True, False], ids=["graph", "eager"])
def test_the_lost_arm_pushes_nothing_and_its_base_stands_from_the_loss_time_on(scene_path, capture):
    """Same seed, same actions, with and without a loss at step 5: identical until then; from the loss step on the
    lost robot's arm actuators exert no force (MuJoCo's own actuator forces) and its base command is zero, in a
    captured step as in an eager one."""
    for step, lossy, plain in _run_side_by_side(scene_path, LOSS_STEP + 3, LOSS_STEP, capture):
        assert (lossy.graph is not None) == (capture and step > 0)
        lost, arm = lossy.lost_robot.numpy(), lossy.arm_actuators.numpy()
        assert set(lost) <= {0, 1} and np.all(lossy.robot_loss_time.numpy() == pytest.approx(0.1))
        force = lossy.solver.mjw_data.actuator_force.numpy()
        plain_force = plain.solver.mjw_data.actuator_force.numpy()
        flags = lossy.robot_lost.numpy()
        if step < LOSS_STEP:
            np.testing.assert_array_equal(lossy.observations["policy"].numpy(), plain.observations["policy"].numpy())
            assert flags.sum() == 0 and np.all(np.abs(force[:, arm.ravel()]) > 0)
            continue
        for w in range(2):
            own, other = arm[lost[w]], arm[1 - lost[w]]
            assert flags[w, lost[w]] == 1 and flags[w, 1 - lost[w]] == 0
            np.testing.assert_array_equal(force[w, own], 0.0)
            assert np.all(np.abs(plain_force[w, own]) > 0) and np.all(np.abs(force[w, other]) > 0)
            np.testing.assert_array_equal(lossy.joint_torques.numpy()[w, lost[w], 12:], 0.0)
            np.testing.assert_array_equal(lossy.base_commands.numpy()[w, lost[w]], 0.0)
            assert np.any(plain.base_commands.numpy()[w, lost[w]] != 0.0)


def test_no_other_robot_observes_the_loss(scene_path):
    """With the physics off (nothing moves, so only information could differ) every observation at and after the loss
    step is the same with and without it; with the physics on, at a loss step before any pad touches the payload, the
    other robot's observation is the one without the loss (to the world's constraint-solver tolerance, which couples
    the robots of a world), while the lost robot's own is not."""
    for step, lossy, plain in _run_side_by_side(scene_path, 3, 1, simulate_physics=False):
        assert lossy.robot_lost.numpy().sum() == (2 if step >= 1 else 0)
        for group in ("policy", "critic"):
            np.testing.assert_array_equal(lossy.observations[group].numpy(), plain.observations[group].numpy())
    for step, lossy, plain in _run_side_by_side(scene_path, 2, 1):
        if step == 1:
            assert np.all(lossy.pad_normal_force.numpy() == 0) and np.all(plain.pad_normal_force.numpy() == 0)
            lost = lossy.lost_robot.numpy()
            a, b = lossy.observations["policy"].numpy(), plain.observations["policy"].numpy()
            for w in range(2):
                np.testing.assert_allclose(a[w, 1 - lost[w]], b[w, 1 - lost[w]], atol=2e-4)
                assert np.abs(a[w, lost[w]] - b[w, lost[w]]).max() > 0.1  # its own arm swings free


def test_the_lost_robot_s_fall_and_contacts_end_nothing_and_another_robot_s_fall_does(scene_path):
    env = make_env(scene_path, randomize=False, observation_noise=False, detect_robot_collisions=True, robot_loss_time=0.0)
    env.actions.zero_()
    env.step()
    lost = env.lost_robot.numpy()
    q = env.state_0.joint_q.numpy()
    roots = env.scene.root_q_index
    # World 0: the other robot put right onto the lost one; world 1: the lost robot rolled onto its side.
    keep = roots[0, 1 - lost[0]]
    q[keep : keep + 7] = q[roots[0, lost[0]] : roots[0, lost[0]] + 7]
    q[keep + 2] += 0.05
    fallen = roots[1, lost[1]]
    q[fallen + 3 : fallen + 7] = [0.7071068, 0.0, 0.0, 0.7071068]
    env.state_0.joint_q.assign(q)
    env.step()
    assert env.robot_collision.numpy().tolist() == [0, 0]
    assert env.terminated.numpy().tolist() == [0, 0] and env.robot_fallen.numpy().sum() == 0
    q = env.state_0.joint_q.numpy()
    other = roots[1, 1 - lost[1]]
    q[other + 3 : other + 7] = [0.7071068, 0.0, 0.0, 0.7071068]
    env.state_0.joint_q.assign(q)
    env.step()
    assert env.terminated.numpy().tolist() == [0, 1]
    assert env.robot_fallen.numpy()[1].tolist() == [int(r != lost[1]) for r in range(2)]


def test_lost_robots_are_reproducible_per_seed_and_change_between_episodes(scene_path):
    def episodes(env, count=6):
        drawn = []
        for _ in range(count):
            env.reset()
            env.step()  # the step counter moves on, as between episodes
            drawn.append(env.lost_robot.numpy().copy())
        return np.stack(drawn)

    first = episodes(make_env(scene_path, robot_loss_time=8.0))
    again = episodes(make_env(scene_path, robot_loss_time=8.0))
    np.testing.assert_array_equal(first, again)
    assert len({tuple(row) for row in first}) > 1


@pytest.mark.parametrize("seconds", [-0.5, float("nan"), 14.0, 30.0])
def test_a_loss_time_outside_the_episode_is_refused(seconds):
    with pytest.raises(DecplmError, match="robot_loss_time must be a time in the 14 s episode"):
        PLMEnvConfig(robot_loss_time=seconds)


def test_losing_a_robot_from_a_team_of_one_is_refused(tmp_path):
    from decplm.sim.evaluation import EvaluationConfig, check_robot_loss_time

    with pytest.raises(DecplmError, match="at least 2 robots, got 1"):
        check_robot_loss_time(8.0, 14.0, 1)
    with pytest.raises(DecplmError, match="robot loss time must be a time in the 14 s episode"):
        EvaluationConfig(robot_loss_time=float("nan"))
    with pytest.raises(DecplmError, match=r"0 <= t < 2 s\), got 3"):
        EvaluationConfig(robot_loss_time=3.0, episode_length=2.0)


# ----------------------------------------------------------------------------------------------------
# evaluation and CLI
# ----------------------------------------------------------------------------------------------------


def test_evaluation_reports_the_lost_robot_of_each_episode(tmp_path):
    from decplm.sim.evaluation import EvaluationConfig, ScriptedPolicy, evaluate_plm, report

    config = EvaluationConfig(payload="box", robot_count=2, episodes=3, world_count=2, device="cpu", episode_length=0.3,
                              robot_loss_time=0.2, seed=1)
    result = evaluate_plm(config, ScriptedPolicy(), work_dir=tmp_path)
    loss = report(result, "test")["robot_loss"]
    assert loss["time"] == 0.2 and len(loss["lost_robot"]) == 3
    # Lost in an episode that still ran at the loss step's start (alive after step 9, the loss taking effect at step 10).
    reached = result.traces.alive[:, 9]
    lost_robot = np.array(loss["lost_robot"])
    assert np.all((lost_robot >= 0) == reached) and np.all(lost_robot < 2)
    assert loss["lost_episodes"] == int(reached.sum()) == sum(loss["lost_per_robot"])
    assert "robot_loss" not in evaluate_plm(EvaluationConfig(payload="box", robot_count=2, episodes=1, world_count=1, device="cpu",
                                                             episode_length=0.1), ScriptedPolicy(), work_dir=tmp_path).summary


@pytest.mark.parametrize("value, message", [("-1", "robot loss time must be a time in the 14 s episode"),
                                            ("nan", "got nan"), ("14", "0 <= t < 14 s")])
def test_eval_plm_refuses_a_bad_loss_time(decplm_cli, tmp_path, value, message):
    result = decplm_cli("eval", "plm", "--policy", "scripted", "--payload", "box", "--robots", "2", "--episodes", "1",
                        "--device", "cpu", "--lose-robot", value, "--json", tmp_path / "out.json")
    assert result.returncode != 0
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out.json").exists()


def test_eval_plm_and_sweep_parse_the_loss(decplm_cli, tmp_path):
    result = decplm_cli("eval", "plm", "--policy", "scripted", "--payload", "box", "--robots", "2", "--episodes", "1",
                        "--lose-robot", "soon", "--json", tmp_path / "out.json")
    assert result.returncode == 2 and "--lose-robot" in result.stderr
    result = decplm_cli("sweep", "--parts", "lose", "--lose-robot", "15", "--out", tmp_path / "sweep")
    assert result.returncode != 0 and "robot loss time must be a time in the 14 s episode" in result.stderr
    result = decplm_cli("sweep", "--parts", "lose", "--lose-robots", "1,3", "--out", tmp_path / "sweep")
    assert result.returncode != 0 and "team sizes of the lose sweep must be between 2 and" in result.stderr


def test_eval_plm_writes_the_loss_into_the_json(decplm_cli, tmp_path):
    out = tmp_path / "out.json"
    result = decplm_cli("eval", "plm", "--policy", "scripted", "--payload", "box", "--robots", "2", "--episodes", "2",
                        "--worlds", "2", "--device", "cpu", "--lose-robot", "0.1", "--json", out, DECPLM_EVAL_EPISODE_LENGTH="0.2")
    assert result.returncode == 0, result.stderr
    loss = json.loads(out.read_text())["robot_loss"]
    assert loss["time"] == 0.1 and len(loss["lost_robot"]) == 2


def test_the_lose_sweep_runs_teams_from_3_with_the_loss_and_records_it(tmp_path, monkeypatch):
    from decplm.sim import sweep
    from decplm.sim.evaluation import EvaluationResult

    assert "lose" in sweep.SWEEP_PARTS and "lose" not in sweep.SweepConfig().parts
    config = sweep.SweepConfig(parts=("lose",), episodes=2)
    jobs = sweep.sweep_jobs(config)
    assert [(j["part"], j["payload"], j["robots"]) for j in jobs] == [("lose", "box", n) for n in range(3, 11)]
    seen = []

    def fake_evaluate(evaluation, policy, **kwargs):  # the sweep's bookkeeping only: evaluate_plm is tested above
        seen.append(evaluation.robot_loss_time)
        R = evaluation.robot_count
        summary = {"mass": 2.0, "episodes": 2, "lin_vel_error": 0.1, "ang_vel_error": 0.1, "height_error": 0.01, "drop_rate": 0.0,
                   "fall_rate": 0.0, "normal_force_per_robot": [10.0] * R, "unstable_episodes": 0, "device": "cpu",
                   "never_lifted_episodes": 0, "fallen_episodes": 0, "robot_contact_episodes": 0,
                   "robot_loss": {"time": evaluation.robot_loss_time, "lost_per_robot": [1, 1] + [0] * (R - 2)}}
        env = SimpleNamespace(scene=SimpleNamespace(pad_shape=np.zeros((1, R), dtype=np.int32)))
        return EvaluationResult(summary=summary, traces=None, env=env)

    monkeypatch.setattr(sweep, "evaluate_plm", fake_evaluate)
    monkeypatch.setattr(sweep, "pad_payload_friction", lambda env: (0.8, 0.6, 1.0))
    csv_path = sweep.run_sweep(sweep.SweepConfig(parts=("lose",), lose_team_sizes=(3, 4), episodes=2), tmp_path, lambda n, s: None)
    rows = sweep.read_rows(csv_path)
    assert seen == [8.0, 8.0]
    assert [(r["robots"], r["robot_loss_time"], r["lost_per_robot"]) for r in rows] == [(3, 8.0, [1, 1, 0]), (4, 8.0, [1, 1, 0, 0])]
    with pytest.raises(DecplmError, match="robot lost at 8 s, and this sweep loses it at 6 s"):
        sweep.pending_jobs(sweep.SweepConfig(parts=("lose",), lose_time=6.0, episodes=2), csv_path)
    from decplm.sim.report import write_report

    report = write_report([csv_path], tmp_path / "report")  # the paper's parts are missing; the lose part is drawn
    assert report.skipped == tuple(f"{p}: no {p} rows in the CSVs" for p in ("team", "mass", "ood"))
    assert tmp_path / "report" / "lose.png" in report.files
    page = (tmp_path / "report" / "report.md").read_text()
    assert "## Beyond the paper: a robot lost mid-carry" in page and "| 3 | 8.0 | 2 |" in page
    assert write_report([csv_path], tmp_path / "only", ("lose",)).skipped == ()
    with pytest.raises(DecplmError, match="unknown part 'lost'; choose from team, mass, ood, lose"):
        write_report([csv_path], tmp_path / "report", ("lost",))
    assert tmp_path / "lose.png" in sweep.write_sweep_outputs(csv_path, tmp_path)