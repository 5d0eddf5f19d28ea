"""Remote policies (ncd_bench.remote): the wire format, a real server process on loopback, and
what happens when the server is slow, lost or answers nonsense."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from ncd_bench.config import load_task
from ncd_bench.exceptions import NcdBenchError, PlanFailedError, RemotePolicyError
from ncd_bench.grasp import GraspBatch
from ncd_bench.policies import make_policy, plan_context
from ncd_bench.remote import serve
from ncd_bench.remote.client import RemotePolicy, parse_remote_name
from ncd_bench.remote.wire import WireError, decode, encode, grasp_reply_array
from ncd_bench.runner import run_benchmark

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --- the wire format ---------------------------------------------------------------------------


def test_wire_round_trip_keeps_arrays_and_header() -> None:
    points = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
    mask = points[:, 2] > 0
    message = decode(encode("plan", {"points": points, "mask": mask}, ids={"scene": 3}))
    assert message.type == "plan" and message.header["ids"] == {"scene": 3}
    np.testing.assert_array_equal(message.arrays["points"], points)
    np.testing.assert_array_equal(message.arrays["mask"], mask)


def test_wire_refuses_what_breaks_the_protocol() -> None:
    frames = encode("plan", {"points": np.zeros((4, 3), np.float32)})
    with pytest.raises(WireError, match="bytes for shape"):
        decode([frames[0], b"\0" * 7])  # a truncated array
    with pytest.raises(WireError, match="data frames"):
        decode(frames[:1])
    other_version = json.loads(bytes(frames[0]))
    other_version["version"] = 99
    with pytest.raises(WireError, match="version 99"):
        decode([json.dumps(other_version).encode(), frames[1]])
    with pytest.raises(WireError, match="not UTF-8 JSON"):
        decode([b"\xff\xfe"])
    with pytest.raises(WireError, match="cannot be sent"):
        encode("plan", {"names": np.array(["a", "b"])})  # strings: not an allowed dtype


def test_grasp_reply_checks_shape_format_and_values() -> None:
    good = np.tile([0.0, 0, 0.05, 0, 0, -1, 0, 0.04, 0.02], (3, 1))
    grasps, fmt, scores = grasp_reply_array(
        decode(encode("grasps", {"grasps": good, "scores": np.arange(3.0)}, format="ncd9"))
    )
    assert fmt == "ncd9" and grasps.shape == (3, 9) and scores.tolist() == [0, 1, 2]
    with pytest.raises(WireError, match=r"\(M, 9\)"):
        grasp_reply_array(decode(encode("grasps", {"grasps": good[:, :5]}, format="ncd9")))
    nan = good.copy()
    nan[1, 0] = np.nan
    with pytest.raises(WireError, match="NaN"):
        grasp_reply_array(decode(encode("grasps", {"grasps": nan}, format="ncd9")))
    with pytest.raises(WireError, match="unknown grasp format"):
        grasp_reply_array(decode(encode("grasps", {"grasps": good}, format="xyz")))


def test_remote_policy_names() -> None:
    policy = make_policy("remote:localhost:5555?timeout=2.5&retries=0&depth=0")
    assert isinstance(policy, RemotePolicy)
    assert (policy.host, policy.port, policy.timeout_s, policy.retries) == (
        "localhost",
        5555,
        2.5,
        0,
    )
    assert policy.send_depth is False and policy.name.startswith("remote:localhost:5555")
    for bad in ("remote:localhost", "remote::5555", "remote:h:99999", "remote:h:1?colour=red"):
        with pytest.raises(NcdBenchError, match="remote"):
            parse_remote_name(bad)


def test_server_module_imports_neither_mujoco_nor_torch() -> None:
    code = (
        "import sys, ncd_bench.remote, ncd_bench.remote.server\n"
        "heavy = [m for m in ('mujoco', 'torch', 'scipy', 'trimesh') if m in sys.modules]\n"
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


# --- a real server process ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def antipodal_server() -> Iterator[int]:
    """examples/remote_policy.py serving `antipodal` in a process of its own."""
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, str(REPO / "examples" / "remote_policy.py"), "--port", str(port)],
        cwd=REPO,
    )
    try:
        policy = RemotePolicy(name="probe", host="127.0.0.1", port=port, timeout_s=60)
        assert policy.hello()["name"] == "antipodal"  # waits for the server to come up
        policy.close()
        yield port
    finally:
        server.terminate()
        server.wait(timeout=30)


def _outcomes(folder: Path) -> list[tuple]:
    records = [json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines()]
    return sorted(
        (r["scene"], r["attempt"], r["outcome"], r["grasp"], r["plan_digest"]) for r in records
    )


def test_a_served_policy_gives_the_in_process_results(
    antipodal_server: int, tmp_path: Path
) -> None:
    remote = f"remote:127.0.0.1:{antipodal_server}"
    run_benchmark("smoke", [remote], tmp_path / "remote", progress=False)
    run_benchmark("smoke", ["antipodal"], tmp_path / "local", progress=False)
    assert _outcomes(tmp_path / "remote") == _outcomes(tmp_path / "local")
    manifest = json.loads((tmp_path / "remote" / "run.json").read_text())
    assert manifest["policies"][remote]["server_name"] == "antipodal"


def test_served_plan_sees_the_attempt_ids() -> None:
    """The request carries the task/scene/attempt ids and the plan stream's entropy."""
    seen: list[dict] = []
    port = free_port()
    thread = _serve_in_thread(lambda r: seen.append(r.ids) or np.zeros((0, 9)), port, requests=1)
    policy = RemotePolicy(name="ids", host="127.0.0.1", port=port, timeout_s=10)
    observation = _observation()  # before the server's thread waits for the one request
    ids = {"task": "smoke", "scene": 1, "seed": 8, "attempt": 2, "rng_seed": [8, 2, 1]}
    context = plan_context(policy, None, np.random.default_rng(0), ids=ids)
    assert len(policy.plan(observation, context)) == 0
    thread.join(timeout=10)
    assert seen == [{**ids, "policy": "ids"}]


# --- failures ----------------------------------------------------------------------------------


def _serve_in_thread(plan_fn: Callable, port: int, requests: int) -> threading.Thread:
    thread = threading.Thread(
        target=serve, args=(plan_fn, port), kwargs={"max_requests": requests}, daemon=True
    )
    thread.start()
    return thread


def _observation():
    """A small real observation of the smoke task's first scene."""
    from ncd_bench.scene import generate_scene
    from ncd_bench.wrist_camera import WristCamera

    task = load_task("smoke")
    scene = generate_scene(task, task.protocol.scene_seed(0))
    with WristCamera(scene, rgb=False) as camera:
        return camera.capture(np.random.default_rng(0))


@pytest.fixture(scope="module")
def observation():
    return _observation()


def _context(policy):
    return plan_context(policy, None, np.random.default_rng(0))


def test_no_server_stops_with_a_clear_error() -> None:
    policy = RemotePolicy(name="lost", host="127.0.0.1", port=free_port(), timeout_s=0.3)
    t0 = time.perf_counter()
    with pytest.raises(RemotePolicyError, match=r"no reply within 0.3 s \(2 tries\).*--resume"):
        policy.hello()
    assert time.perf_counter() - t0 < 5


def test_a_server_that_never_answers_times_out(observation) -> None:
    import zmq

    port = free_port()
    silent = zmq.Context.instance().socket(zmq.REP)
    silent.bind(f"tcp://127.0.0.1:{port}")  # takes requests, answers none
    try:
        policy = RemotePolicy(name="slow", host="127.0.0.1", port=port, timeout_s=0.3, retries=0)
        with pytest.raises(RemotePolicyError, match="no reply within 0.3 s"):
            policy.plan(observation, _context(policy))
    finally:
        silent.close(linger=0)


@pytest.mark.parametrize(
    ("reply", "expected"),
    [
        (np.zeros((4, 5)), "9 .x, v, phi, w, d. or 17"),  # wrong shape, refused by the server
        (np.full((2, 9), np.nan), "NaN"),  # NaN grasps
        (np.tile([0.0, 0, 0.05, 0, 0, 0, 0, 0.04, 0.02], (2, 1)), "zero length"),  # v = 0
    ],
)
def test_malformed_replies_fail_the_plan_not_the_run(observation, reply, expected) -> None:
    port = free_port()
    _serve_in_thread(lambda request: reply, port, requests=1)
    policy = RemotePolicy(name="bad", host="127.0.0.1", port=port, timeout_s=10)
    with pytest.raises(PlanFailedError, match=expected):
        policy.plan(observation, _context(policy))


def test_a_detector_that_raises_gives_a_recorded_no_grasp_attempt() -> None:
    """Through the episode loop: the attempt is `no_grasp` with the detector's message, and the
    protocol goes on to the next attempt."""
    from ncd_bench.episode import Episode
    from ncd_bench.executor import GraspOutcome
    from ncd_bench.scene import generate_scene
    from ncd_bench.wrist_camera import WristCamera

    def broken(request):
        raise RuntimeError("CUDA out of memory")

    port = free_port()
    _serve_in_thread(broken, port, requests=2)
    policy = RemotePolicy(name="broken", host="127.0.0.1", port=port, timeout_s=10)
    task = load_task("smoke")
    scene = generate_scene(task, task.protocol.scene_seed(0))
    with WristCamera(scene, rgb=False) as camera:
        episode = Episode(task, scene, task.protocol.scene_seed(0), camera, scene_index=0)
        for _ in range(2):
            attempt = episode.attempt(episode.plan(policy, episode.observe()))
            assert attempt.result.outcome is GraspOutcome.NO_GRASP
            assert "plan failed: RuntimeError: CUDA out of memory" in attempt.result.message
    assert episode.stop_reason == "attempts"


def test_a_lost_server_keeps_what_was_measured_and_resume_goes_on(tmp_path: Path) -> None:
    """The server answers the run's hello and scene 0's two plans, then is gone: scene 1's plan
    stops the run with the error, scene 0's results kept; with the server back, --resume
    finishes the task, and the folder equals one run straight through."""
    from ncd_bench.remote.client import serve_policy

    port = free_port()
    name = f"remote:127.0.0.1:{port}?timeout=1&retries=0"
    out = tmp_path / "run"
    # smoke: 2 attempts in every scene (3 objects, none cleared in 2)
    first = threading.Thread(
        target=serve_policy, args=("antipodal", port), kwargs={"max_requests": 3}, daemon=True
    )
    first.start()
    with pytest.raises(RemotePolicyError, match="no reply"):
        run_benchmark("smoke", [name], out, progress=False)
    first.join(timeout=10)
    assert {r[0] for r in _outcomes(out)} == {0}  # scene 0 kept (scene 1 was cut off)
    done = [json.loads(x) for x in (out / "scenes_done.jsonl").read_text().splitlines()]
    assert [d["scene"] for d in done] == [0]

    stop = threading.Event()
    again = threading.Thread(
        target=serve_policy, args=("antipodal", port), kwargs={"should_stop": stop.is_set}
    )
    again.start()
    try:
        run_benchmark("smoke", [name], out, resume=True, progress=False)
    finally:
        stop.set()
        again.join(timeout=10)
    run_benchmark("smoke", ["antipodal"], tmp_path / "straight", progress=False)
    assert _outcomes(out) == _outcomes(tmp_path / "straight")


def test_grasps_in_graspnet_format_are_converted(observation) -> None:
    grasps = GraspBatch.from_array(
        np.tile([0.0, 0, 0.05, 0, 0, -1, 0.3, 0.04, 0.02], (2, 1)), scores=[0.9, 0.1]
    )
    port = free_port()
    _serve_in_thread(lambda request: grasps.to_graspnet(), port, requests=1)
    policy = RemotePolicy(name="gn", host="127.0.0.1", port=port, timeout_s=10)
    planned = policy.plan(observation, _context(policy))
    np.testing.assert_allclose(planned.array, grasps.array, atol=1e-9)
    np.testing.assert_allclose(planned.scores, [0.9, 0.1])


def test_a_served_learned_policy_plans_as_in_process_on_two_workers(tmp_path: Path) -> None:
    """`ncd` served from a second process to a run on 2 workers gives the plans (digests) and
    outcomes of `ncd` in-process on 1 worker: the wire loses nothing and the server plans on the
    same threads and streams."""
    port = free_port()
    server = subprocess.Popen(
        [
            sys.executable,
            str(REPO / "examples" / "remote_policy.py"),
            "--policy",
            "ncd",
            "--port",
            str(port),
        ],
        cwd=REPO,
    )
    try:
        remote = f"remote:127.0.0.1:{port}?depth=0"
        run_benchmark("smoke", [remote], tmp_path / "remote", workers=2, progress=False)
    finally:
        server.terminate()
        server.wait(timeout=30)
    run_benchmark("smoke", ["ncd"], tmp_path / "local", workers=1, progress=False)
    assert _outcomes(tmp_path / "remote") == _outcomes(tmp_path / "local")
