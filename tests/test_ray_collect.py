"""`vlascope collect --ray`: the same store as the local path, resume and shards, an actor
killed mid-episode (retried, or reported failed), a killed driver, usage errors.

Every cluster here is on loopback: one Ray runtime for the module (``ray.init`` with 2 CPUs,
no dashboard), a second one inside the `--ray local` command of the driver-kill test, and the
slow two-node test's ``ray start`` child processes. Processes are ended by their ids.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from vlascope_gym.cli import main as vlascope  # noqa: E402
from vlascope_gym.data import RolloutDataset  # noqa: E402
from vlascope_gym.perturb import ShiftSampler  # noqa: E402
from vlascope_gym.runs.collection import collect, rollout_id  # noqa: E402
from vlascope_gym.runs.ray_collection import init_local  # noqa: E402

# 1 task x (2 in-distribution + camera + layout), 10-action budget, 32 px: the oracle's.
SETTINGS = dict(agent="oracle", camera_size=32, max_steps=10, progress=False)
SMALL = (
    "--agent oracle --tasks 1 --id-per-task 2 --ood-per-type 1 --types camera,layout "
    "--camera-size 32 --max-steps 10 --seed 3"
).split()
PROTOCOL = ShiftSampler([1], id_per_task=2, ood_per_type=1, seed=3, types=("camera", "layout"))
ACTOR_AT_WORK = "ray::CollectActor.run"  # the process title of an actor playing an episode


def descendants(pid: int) -> list[int]:
    """Process ids below ``pid`` (Linux /proc), children first."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            children.setdefault(int(stat.rsplit(")", 1)[1].split()[1]), []).append(int(entry))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def title(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
    except OSError:
        return ""


def kill_tree(proc: subprocess.Popen) -> None:
    """SIGKILL a child started in its own session: its process group, then every process
    that was below it (Ray's daemons and workers), by their ids."""
    below = descendants(proc.pid)  # before they lose their parent
    os.killpg(proc.pid, signal.SIGKILL)
    for pid in below:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait()


class ActorKiller(threading.Thread):
    """SIGKILLs the first Ray actor of this process seen playing an episode, ``times`` times."""

    def __init__(self, times: int = 1) -> None:
        super().__init__(daemon=True)
        self.times = times
        self.killed: list[int] = []
        self.stop = threading.Event()

    def __enter__(self) -> ActorKiller:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.join()

    def run(self) -> None:
        while not self.stop.is_set() and len(self.killed) < self.times:
            for pid in descendants(os.getpid()):
                if pid not in self.killed and title(pid).startswith(ACTOR_AT_WORK):
                    os.kill(pid, signal.SIGKILL)
                    self.killed.append(pid)
                    break
            time.sleep(0.01)


def wait_for_a_rollout(proc: subprocess.Popen, log: Path, timeout_s: float = 400) -> None:
    """Until the command's progress bar (its stderr in ``log``) counts 1-3 of 4 rollouts."""
    deadline = time.monotonic() + timeout_s
    while not re.search(r"rollouts: +\d+%.*\b[1-3]/4\b", log.read_text()):
        assert proc.poll() is None, f"the collection ended early:\n{log.read_text()}"
        assert time.monotonic() < deadline, f"no rollout reported in {timeout_s:.0f} s"
        time.sleep(0.05)


def assert_same_store(store: Path, reference: Path) -> None:
    """Same rollout ids and, rollout by rollout, outcome, length, commands, z0 and the rest."""
    ours = {r.rollout_id: r for r in RolloutDataset(store, strict=True, verify_data=True)}
    ref = {r.rollout_id: r for r in RolloutDataset(reference, strict=True)}
    assert sorted(ours) == sorted(ref)
    for rid, r in ref.items():
        o = ours[rid]
        assert (o.success, o.T, o.instruction, o.shift) == (r.success, r.T, r.instruction, r.shift)
        for name in ("z0", "commands", "actions", "representations"):
            np.testing.assert_array_equal(getattr(o, name), getattr(r, name), err_msg=rid)
    assert RolloutDataset(store).manifest == RolloutDataset(reference).manifest


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The protocol collected by the local path, in this process."""
    store = tmp_path_factory.mktemp("reference") / "store"
    assert collect(PROTOCOL, store, **SETTINGS).complete
    return store


@pytest.fixture(scope="module")
def cluster():
    """A Ray runtime on loopback for this module; collect() uses it (a process connected to
    Ray keeps its connection)."""
    init_local(num_cpus=2)
    yield
    ray.shutdown()


def test_ray_gives_the_store_of_the_local_path_with_shards_and_resume(cluster, reference, tmp_path):
    store = tmp_path / "store"
    first = collect(PROTOCOL, store, ray="local", workers=2, shard=(2, 2), **SETTINGS)
    assert first.complete and first.already == 0 and len(first.recorded) == 2
    shard_ids = [rollout_id(s) for s in PROTOCOL.specs[1::2]]
    assert sorted(p.stem for p in store.glob("*.h5")) == sorted(shard_ids)
    # The whole protocol now: the second shard's rollouts are kept, the rest recorded.
    before = {p.name: p.stat().st_ino for p in store.glob("*.h5")}
    second = collect(PROTOCOL, store, ray="local", workers=2, **SETTINGS)
    assert second.complete and second.already == 2 and len(second.recorded) == 2
    assert {r.rollout_id for r in second.recorded}.isdisjoint(shard_ids)
    assert all(store.joinpath(n).stat().st_ino == ino for n, ino in before.items())
    assert_same_store(store, reference)


def test_ray_stores_frames_at_the_jpeg_quality_asked_as_the_local_path_does(cluster, tmp_path):
    one = ShiftSampler([1], id_per_task=1, ood_per_type=0, seed=3)
    settings = {**SETTINGS, "record_frames": True, "jpeg_quality": 60}
    assert collect(one, tmp_path / "local", **settings).complete
    assert collect(one, tmp_path / "ray", ray="local", workers=1, **settings).complete
    local, on_ray = RolloutDataset(tmp_path / "local"), RolloutDataset(tmp_path / "ray")
    assert on_ray.manifest.frames["jpeg_quality"] == 60 == local.manifest.frames["jpeg_quality"]
    np.testing.assert_array_equal(on_ray.frames(0), local.frames(0))


def test_an_actor_killed_mid_episode_loses_only_that_episode_which_is_retried(
    cluster, reference, tmp_path
):
    store = tmp_path / "store"
    with ActorKiller(times=1) as killer:
        result = collect(PROTOCOL, store, ray="local", workers=2, attempts=2, **SETTINGS)
    assert len(killer.killed) == 1, "no actor was seen playing an episode"
    assert result.complete and result.failed == [] and len(result.recorded) == 4
    assert_same_store(store, reference)


def test_an_episode_whose_actors_all_die_is_reported_with_its_spec(cluster, reference, tmp_path):
    store = tmp_path / "store"
    with ActorKiller(times=1) as killer:
        result = collect(PROTOCOL, store, ray="local", workers=1, attempts=1, **SETTINGS)
    assert len(killer.killed) == 1
    assert not result.complete and len(result.failed) == 1
    spec, reason = result.failed[0]
    assert spec in PROTOCOL.specs and "died on all 1 attempt(s)" in reason
    # The others were played by a replacement actor; a later run (here without Ray) does it.
    assert len(result.recorded) == 3 and rollout_id(spec) not in {p.stem for p in store.glob("*")}
    again = collect(PROTOCOL, store, **SETTINGS)
    assert again.complete and [e.rollout_id for e in again.recorded] == [rollout_id(spec)]
    assert_same_store(store, reference)


def test_a_killed_driver_loses_nothing_written_and_the_command_resumes(reference, tmp_path):
    """`vlascope collect --ray local` (its own Ray runtime) killed with SIGKILL, with every
    process it started, once rollouts are landing; the same command then completes."""
    store = tmp_path / "store"
    cmd = [sys.executable, "-m", "vlascope_gym.cli", "collect", *SMALL, "--out", str(store),
           "--ray", "local", "--workers", "2"]  # fmt: skip
    log = tmp_path / "progress.txt"
    with open(log, "w") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    try:
        wait_for_a_rollout(proc, log)
    finally:
        kill_tree(proc)
    survived = {p.name: p.stat().st_ino for p in store.glob("*.h5")}
    assert 1 <= len(survived) < 4, "killed too late to test a resume"
    RolloutDataset(store, strict=True, verify_data=True)  # every written file is whole
    assert vlascope(["collect", *SMALL, "--out", str(store), "--ray", "local"]) == 0
    assert all(store.joinpath(n).stat().st_ino == ino for n, ino in survived.items())
    assert_same_store(store, reference)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--gpus-per-worker", "1"], "--gpus-per-worker is for --ray"),
        (["--ray", "local", "--gpus-per-worker", "nan"], "number of GPUs in 0-16"),
        (["--ray", "local", "--gpus-per-worker", "1e9"], "number of GPUs in 0-16"),
        (["--ray", "local", "--attempts", "0"], "--attempts must be an int in 1-100"),
        (["--ray", " "], "--ray needs a cluster address"),
    ],
)
def test_usage_errors(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as exit_info:
        vlascope(["collect", *argv, "--out", str(tmp_path / "store")])
    out, err = capsys.readouterr()
    assert exit_info.value.code == 2 and out == "" and message in err
    assert not (tmp_path / "store").exists()


def test_bad_ray_options_and_help_without_ray(tmp_path):
    with pytest.raises(ValueError, match="gpus_per_worker must be a number in 0-16"):
        collect(PROTOCOL, tmp_path, ray="local", gpus_per_worker=-1, **SETTINGS)
    with pytest.raises(ValueError, match="attempts must be an int in 1-100"):
        collect(PROTOCOL, tmp_path, ray="local", attempts=0, **SETTINGS)
    assert not any(tmp_path.iterdir())
    code = (
        "import sys; from vlascope_gym.cli import main\n"
        "try: main(['collect', '--help'])\n"
        "except SystemExit: pass\n"
        "assert 'ray' not in sys.modules, 'vlascope collect --help imported ray'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, stdout=subprocess.DEVNULL)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# Ray 2.59+ starts `ray start` clusters on this machine with token authentication: every
# process of the cluster and its clients must say so (the token is ~/.ray/auth_token).
TOKEN_AUTH = {**os.environ, "RAY_AUTH_MODE": "token"}


def start_node(*args: str) -> subprocess.Popen:
    """`ray start ARGS --block` on loopback with 1 CPU, as a child process in its own group."""
    ray_bin = str(Path(sys.executable).with_name("ray"))
    cmd = [ray_bin, "start", *args, "--node-ip-address", "127.0.0.1", "--num-cpus", "1",
           "--block", "--disable-usage-stats"]  # fmt: skip
    return subprocess.Popen(
        cmd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        env=TOKEN_AUTH,
    )


def alive_nodes(address: str) -> int:
    code = f"import ray; ray.init(address={address!r}); print(sum(n['Alive'] for n in ray.nodes()))"
    run = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=TOKEN_AUTH
    )
    return int(run.stdout.split()[-1]) if run.returncode == 0 and run.stdout.split() else 0


@pytest.mark.slow
def test_two_nodes_on_loopback_and_a_node_that_leaves(reference, tmp_path):
    """A head and a second node (`ray start ... --block` child processes, 1 CPU each), one
    actor on each; the driver is a command connected by address. The second node is ended
    (all its processes killed) once a rollout has landed: the command still completes the
    store, the same as the local path's."""
    port = free_port()
    address = f"127.0.0.1:{port}"
    nodes = [start_node("--head", "--port", str(port), "--include-dashboard=false")]
    try:
        nodes.append(start_node("--address", address))
        deadline = time.monotonic() + 180
        while alive_nodes(address) < 2:
            assert time.monotonic() < deadline, "the two-node cluster did not come up"
            time.sleep(2)
        store = tmp_path / "store"  # the driver in its own process: this one may hold Ray
        cmd = [sys.executable, "-m", "vlascope_gym.cli", "collect", *SMALL, "--out", str(store),
               "--ray", address, "--workers", "2"]  # fmt: skip
        log = tmp_path / "progress.txt"
        with open(log, "w") as err:
            driver = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=TOKEN_AUTH)
        try:
            wait_for_a_rollout(driver, log)
            kill_tree(nodes.pop())  # the second node leaves
            assert driver.wait(timeout=400) == 0, log.read_text()
        finally:
            if driver.poll() is None:
                driver.kill()
                driver.wait()
        assert_same_store(store, reference)
    finally:
        for node in nodes:
            kill_tree(node)


def test_the_recorder_takes_a_path_or_a_writer_not_both(tmp_path):
    import gymnasium as gym

    from vlascope_gym.data import RolloutWriter
    from vlascope_gym.wrappers import RolloutRecorder

    class Agent:
        last_step = None
        z0_dim, d_h = 4, 8

        def reset(self):
            pass

        def act(self, obs):
            raise NotImplementedError

    env = gym.make("MountainCarContinuous-v0")
    writer = RolloutWriter(tmp_path / "store")
    with pytest.raises(ValueError, match="leave out path, agent_config"):
        RolloutRecorder(env, agent=Agent(), path=tmp_path, writer=writer, agent_config={})
    with pytest.raises(ValueError, match="needs path="):
        RolloutRecorder(env, agent=Agent())
    with pytest.raises(TypeError, match="writer must be a RolloutWriter"):
        RolloutRecorder(env, agent=Agent(), writer=str(tmp_path))
    assert RolloutRecorder(env, agent=Agent(), writer=writer).writer is writer
    assert not (tmp_path / "store").exists()
