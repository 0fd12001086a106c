"""A robot that lives for a thousand hours: its state's size and a restart's time to READY.

    python bench/long_life.py [--hours 1000] [--every 100] [--time-scale 3000] [--max-mb 500]

``maggied`` runs ``model-based`` on the emulated ``lab_real``, told the lab, time-scaled, in
lives of ``--every`` robot-hours: each life is a restart on the state the last one left,
timed from the process's start to its READY line. Two robots side by side, the same seed:
one with the retention (``[maggied.retention] max_mb``), one without (a bound so large that
nothing is ever cut, as the service was before). Every ``--every`` hours it prints each
one's state (MB, journal segments, decision logs) and its restart time; at the end, each
one's exploit secure fraction from its own decision logs (mean and 95 % interval over the
lives), and the size and restart time extrapolated to a robot-year.

Restart times are wall time on this machine, printed beside the same figure of the robot
without retention measured in the same run (their ratio), not against a fixed number.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))

from maggie_hw.loop.stats import t975  # noqa: E402
from maggie_hw.service.readers.log_set import LogSet  # noqa: E402
from maggie_hw.service.state.retention import rotated_logs, state_size  # noqa: E402
from maggie_hw.service.state.segments import journal_set  # noqa: E402

from service_helpers import Daemon  # noqa: E402

YEAR_H = 8766.0


class Robot:
    """One maggied state directory, lived in lives of a few robot-hours."""

    def __init__(self, root: Path, name: str, scale: float, max_mb: float) -> None:
        self.dir = root / name
        self.dir.mkdir()
        self.name = name
        self.config = self.dir / "maggied.toml"
        self.config.write_text(
            "[maggied]\nscenario = \"lab\"\nworld = \"lab_real\"\npolicy = \"model-based\"\n"
            f"hardware = \"sim\"\ntime_scale = {scale}\nstate_dir = \"state\"\n"
            f"socket = \"ctl.sock\"\nseed = 7\n[maggied.retention]\nmax_mb = {max_mb}\n")
        self.restarts: list[float] = []
        self.secure: list[float] = []          # exploit secure fraction of each life

    def live(self, hours: float) -> None:
        """One life of ``hours`` robot-hours; its time to READY kept."""
        start = time.perf_counter()
        daemon = Daemon(self.config, "--hours", str(hours))
        try:
            daemon.wait_ready()
        except AssertionError as exc:
            raise SystemExit(f"{self.name}: maggied failed: {str(exc)[-2000:]}") from None
        ready = time.perf_counter() - start
        daemon.drain()
        if daemon.proc.returncode != 0:
            raise SystemExit(f"{self.name}: maggied failed: {daemon.stderr_now()[-2000:]}")
        self.restarts.append(ready)

    def state(self) -> str:
        d = self.dir / "state"
        logs = len(rotated_logs(d)) + 1
        return (f"{state_size(d) / 1e6:7.1f} MB, {len(journal_set(d)):3d} segments, "
                f"{logs:4d} decision logs, READY in {self.restarts[-1]:5.2f} s")

    def exploit_secure(self, since_h: float) -> tuple[float, float]:
        """The secure fraction of the exploit steps kept in the decision logs after ``since_h``
        robot-hours, by blocks of 100 h: (mean, 95 % half-width)."""
        blocks: dict[int, list[float]] = {}
        with LogSet([self.dir / "state"], say=False) as log:
            for row in log.rows():
                if row["phase"] != "exploit" or row["time_s"] < since_h * 3600:
                    continue
                b = blocks.setdefault(int(row["time_s"] // 360000), [0.0, 0.0])
                b[0] += row["secure_s"]
                b[1] += row["duration_s"]
        fractions = [s / d for s, d in blocks.values() if d > 0]
        n = len(fractions)
        mean = sum(fractions) / n
        sd = math.sqrt(sum((f - mean) ** 2 for f in fractions) / (n - 1)) if n > 1 else math.inf
        return mean, t975(n - 1) * sd / math.sqrt(n) if n > 1 else math.inf


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", type=float, default=1000.0)
    ap.add_argument("--every", type=float, default=100.0)
    ap.add_argument("--time-scale", type=float, default=3000.0)
    ap.add_argument("--max-mb", type=float, default=500.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        kept = Robot(Path(tmp), "retention", a.time_scale, a.max_mb)
        whole = Robot(Path(tmp), "none", a.time_scale, 1e9)
        print(f"long life: maggied model-based on lab_real (told the lab), time scale {a.time_scale:g}, "
              f"lives of {a.every:g} robot-hours; retention max_mb {a.max_mb:g} against none", flush=True)
        lived = 0.0
        while lived < a.hours:
            threads = [threading.Thread(target=r.live, args=(a.every,)) for r in (kept, whole)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            lived += a.every
            ratio = kept.restarts[-1] / whole.restarts[-1]
            print(f"{lived:6.0f} h  retention: {kept.state()}   none: {whole.state()}   "
                  f"restart ratio {ratio:.2f}", flush=True)
        for r in (kept, whole):
            mean, half = r.exploit_secure(a.every)
            size = state_size(r.dir / "state") / 1e6
            year = (f"held within max_mb = {a.max_mb:g} at any age" if r is kept else
                    f"growing: about {size * YEAR_H / lived:.0f} MB after a robot-year")
            print(f"{r.name}: exploit secure {100 * mean:.1f} ± {100 * half:.1f} % (blocks of 100 h "
                  f"of the logs kept, after the first life); state {size:.1f} MB after {lived:g} h, "
                  f"{year}", flush=True)
        firsts, lasts = kept.restarts[1:3], kept.restarts[-2:]
        print(f"retention: restart {sum(firsts) / len(firsts):.2f} s at {2 * a.every:g} h, "
              f"{sum(lasts) / len(lasts):.2f} s at {lived:g} h; without: "
              f"{sum(whole.restarts[1:3]) / 2:.2f} s and {sum(whole.restarts[-2:]) / 2:.2f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
