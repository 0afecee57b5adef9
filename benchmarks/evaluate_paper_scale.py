"""Wall time, CPU time and peak memory of `vlascope evaluate` on a paper-scale store.

The store (1,900 rollouts, d_h = 4096, float16, as `benchmarks/synthetic_store.py`
writes it; created first if missing) is evaluated by the real command in a subprocess
under GNU time (``/usr/bin/time -v``), which reports the wall clock, user + system CPU
seconds and the maximum resident set size of the largest process. The command's worker
processes share the parent's memory copy-on-write, so the memory figure that counts is
the peak of the whole process tree's proportional set size (PSS, shared pages split
between the processes that map them), sampled every half second from
``/proc/PID/smaps_rollup``. The baseline, measured in the same run, is
one plain pass that reads every rollout of the store (``RolloutDataset`` iteration), the
I/O floor any evaluation pays at least once; the report gives the ratio. The load
average is recorded before and after, because other processes share the cores.

    python benchmarks/evaluate_paper_scale.py STORE [--repeats 1] [--json F] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from synthetic_store import write_store  # noqa: E402

from vlascope_gym.data import RolloutDataset  # noqa: E402


def read_pass(store: Path) -> float:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = RolloutDataset(store)
    start = time.perf_counter()
    for r in ds:
        del r
    return time.perf_counter() - start


def _field(text: str, name: str) -> str:
    m = re.search(rf"^\s*{re.escape(name)}: (.+)$", text, re.MULTILINE)
    if m is None:
        raise RuntimeError(f"/usr/bin/time -v printed no {name!r}:\n{text[-2000:]}")
    return m.group(1).strip()


def _seconds(clock: str) -> float:
    parts = [float(p) for p in clock.split(":")]
    return sum(p * 60**i for i, p in enumerate(reversed(parts)))


def _descendants(root: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in os.scandir("/proc"):
        if entry.name.isdigit():
            try:
                stat = Path(entry.path, "stat").read_text()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += children.get(pid, [])
    return out


def _pss_mib(pids: list[int]) -> float:
    total = 0
    for pid in pids:
        try:
            text = Path(f"/proc/{pid}/smaps_rollup").read_text()
        except OSError:
            continue
        total += int(re.search(r"^Pss:\s+(\d+) kB", text, re.MULTILINE).group(1))
    return total / 1024


class PeakPss(threading.Thread):
    """Samples the process tree's total PSS until stopped; ``peak_mib`` is the maximum."""

    def __init__(self, pid: int, interval: float = 0.5) -> None:
        super().__init__(daemon=True)
        self.pid, self.interval, self.peak_mib = pid, interval, 0.0
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.wait(self.interval):
            self.peak_mib = max(self.peak_mib, _pss_mib(_descendants(self.pid)))

    def stop(self) -> float:
        self._stop_event.set()
        self.join()
        return self.peak_mib


def timed_evaluate(store: Path, out: Path, extra: list[str]) -> dict:
    cmd = ["/usr/bin/time", "-v", sys.executable, "-m", "vlascope_gym.cli", "evaluate"]
    cmd += [str(store), "--out", str(out), *extra]
    load_before = os.getloadavg()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sampler = PeakPss(proc.pid)
    sampler.start()
    stdout, stderr = proc.communicate()
    peak_pss = sampler.stop()
    load_after = os.getloadavg()
    proc.stdout, proc.stderr = stdout, stderr
    if proc.returncode != 0:
        raise RuntimeError(f"vlascope evaluate failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    err = proc.stderr
    return {
        "wall_s": _seconds(_field(err, "Elapsed (wall clock) time (h:mm:ss or m:ss)")),
        "cpu_s": float(_field(err, "User time (seconds)"))
        + float(_field(err, "System time (seconds)")),
        "max_rss_mib": int(_field(err, "Maximum resident set size (kbytes)")) / 1024,
        "peak_pss_mib": peak_pss,
        "loadavg_1min_before": load_before[0],
        "loadavg_1min_after": load_after[0],
        "stages_s": json.loads((out / "timing.json").read_text()),
        "summary": proc.stdout.strip().splitlines()[-2:],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("store", type=Path, help="paper-scale store (written here if missing)")
    p.add_argument("--repeats", type=int, default=1, help="runs of each measurement")
    p.add_argument("--json", type=Path, help="also write the results here")
    p.add_argument("--keep", type=Path, help="write the (last) report here instead of a temp dir")
    p.add_argument("evaluate_args", nargs="*", help="extra `vlascope evaluate` options")
    a = p.parse_args()
    if not (a.store / "dataset.json").exists():
        write_store(a.store)
    reads, runs = [], []
    for _ in range(a.repeats):
        reads.append(read_pass(a.store))
        if a.keep is not None:
            runs.append(timed_evaluate(a.store, a.keep, a.evaluate_args))
            continue
        with tempfile.TemporaryDirectory() as out:
            runs.append(timed_evaluate(a.store, Path(out), a.evaluate_args))
    wall = statistics.median(r["wall_s"] for r in runs)
    result = {
        "store": str(a.store),
        "cpu_count": os.cpu_count(),
        "read_pass_s": statistics.median(reads),
        "wall_s": wall,
        "cpu_s": statistics.median(r["cpu_s"] for r in runs),
        "max_rss_mib": max(r["max_rss_mib"] for r in runs),
        "peak_pss_mib": max(r["peak_pss_mib"] for r in runs),
        "wall_over_read_pass": wall / statistics.median(reads),
        "runs": runs,
    }
    text = json.dumps(result, indent=1)
    print(text)
    if a.json:
        a.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
