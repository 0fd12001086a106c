"""How much the CAN stack costs: decode throughput, CPU at a saturated bus, latency.

    python bench/can_stack.py [--frames N] [--seconds S]

1. Frames per second the drivers decode (cantools, checks, events) against python-can's raw
   ``recv`` on the same virtual bus, both in this run: the ratio is the price of decoding.
2. CPU share of one core for the drivers at a saturated 1 Mbit/s bus (8,000 frames/s): the
   process's CPU time with the drivers listening, minus the same traffic without them.
3. Frame -> decision latency: from a status frame leaving the sender to the control loop
   having moved the object machine and chosen an action on the new observation; p50/p99,
   on an idle bus and under the saturated load.
"""

from __future__ import annotations

import argparse
import threading
import time

import can
import numpy as np

from maggie_hw.clock import RealClock
from maggie_hw.codec import Codec
from maggie_hw.decision.agent import Agent
from maggie_hw.robot.board_drivers import RobotDrivers
from maggie_hw.robot.env import RobotEnv
from maggie_hw.scenario import load_scenario

codec = Codec()


def traffic(n: int, with_base_status: bool = True) -> list[can.Message]:
    """A realistic mix: statuses, sound, heartbeats (the latency probe's own base status
    is left out of the load so that the load cannot answer for it)."""
    base = (codec.encode("BASE_Status", NavState="moving", Location=0, Seq=1, Ack="accepted")
            if with_base_status else codec.encode("IR_Heartbeat", NodeState="operational"))
    kinds = [codec.encode("BATTERY_Status", Level=80.0, Voltage=26.0, Current=-1.5, Charger="unplugged",
                          Cutoff="off", Counter=1),
             base, codec.encode("IR_Sound", Level=38.0),
             codec.encode("BASE_Heartbeat", NodeState="operational")]
    out = []
    for i in range(n):
        m = kinds[i % len(kinds)]
        data = bytearray(m.data)
        if i % 4 == 0:                                   # battery level changes every frame
            data[0] = i % 256
        out.append(can.Message(arbitration_id=m.arbitration_id, data=bytes(data), is_extended_id=False))
    return out


def throughput(n: int) -> tuple[float, float]:
    frames = traffic(n)
    tx = can.Bus(interface="virtual", channel="bench-tp")
    raw = can.Bus(interface="virtual", channel="bench-tp")
    dec = can.Bus(interface="virtual", channel="bench-tp")
    for f in frames:
        tx.send(f)
    t0 = time.perf_counter()
    for _ in range(n):
        raw.recv(0)
    raw_fps = n / (time.perf_counter() - t0)
    drivers = RobotDrivers(dec, RealClock(), codec)
    listeners = drivers.listeners
    t0 = time.perf_counter()
    for _ in range(n):
        msg = dec.recv(0)
        for listener in listeners:
            listener.on_message_received(msg)
    dec_fps = n / (time.perf_counter() - t0)
    for b in (tx, raw, dec):
        b.shutdown()
    return raw_fps, dec_fps


def paced_sender(bus: can.BusABC, rate: float, seconds: float, stop: threading.Event,
                 with_base_status: bool = True) -> int:
    frames = traffic(1024, with_base_status)
    period = 1.0 / rate
    t_next = time.perf_counter()
    sent = 0
    end = t_next + seconds
    while not stop.is_set() and time.perf_counter() < end:
        for _ in range(40):                              # bursts of 40 keep the pacing cheap
            bus.send(frames[sent % len(frames)])
            sent += 1
        t_next += 40 * period
        delay = t_next - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    return sent


def cpu_share(rate: float, seconds: float) -> tuple[float, float, float]:
    def run(with_drivers: bool) -> tuple[float, float]:
        tx = can.Bus(interface="virtual", channel="bench-cpu")
        rx = can.Bus(interface="virtual", channel="bench-cpu")
        drivers = RobotDrivers(rx, RealClock(), codec)
        listeners = drivers.listeners if with_drivers else [lambda m: None]
        notifier = can.Notifier(rx, listeners)
        stop = threading.Event()
        c0, w0 = time.process_time(), time.perf_counter()
        sent = paced_sender(tx, rate, seconds, stop)
        time.sleep(0.05)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        notifier.stop()
        tx.shutdown()
        rx.shutdown()
        return cpu / wall, sent / wall

    base, _ = run(False)
    full, fps = run(True)
    return base, full, fps


def latency(samples: int, load_rate: float | None) -> list[float]:
    scenario = load_scenario("lab")
    clock = RealClock()
    tx = can.Bus(interface="virtual", channel="bench-lat")
    rx = can.Bus(interface="virtual", channel="bench-lat")
    drivers = RobotDrivers(rx, clock, codec)
    notifier = can.Notifier(rx, drivers.listeners)
    env = RobotEnv(scenario, drivers, clock)
    agent = Agent(scenario, "oql", np.random.default_rng(0))
    stop = threading.Event()
    loader = None
    if load_rate:
        load_bus = can.Bus(interface="virtual", channel="bench-lat")
        loader = threading.Thread(target=paced_sender, args=(load_bus, load_rate, 1e9, stop, False),
                                  daemon=True)
        loader.start()
    out = []
    locations = [1, 0]                  # the place numbered 1, then elsewhere
    for i in range(samples):
        loc = locations[i % 2]
        msg = codec.encode("BASE_Status", NavState="arrived", Location=loc, Seq=i % 256, Ack="accepted")
        t0 = time.perf_counter()
        tx.send(msg)
        while env.perception.location != loc or env.drivers.base.status is None \
                or env.drivers.base.status.seq != i % 256:
            env.pump(0.002)
        agent.decide(env.observation())
        out.append(time.perf_counter() - t0)
        time.sleep(0.002)
    stop.set()
    if loader:
        loader.join()
        load_bus.shutdown()
    notifier.stop()
    tx.shutdown()
    rx.shutdown()
    return out


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=50_000)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--samples", type=int, default=500)
    args = parser.parse_args()

    raw_fps, dec_fps = throughput(args.frames)
    print(f"1. throughput on one virtual bus, {args.frames} frames:")
    print(f"   python-can raw recv        {raw_fps:>10,.0f} frames/s   (baseline)")
    print(f"   recv + drivers' decode     {dec_fps:>10,.0f} frames/s   ratio {dec_fps / raw_fps:.2f}")
    base, full, fps = cpu_share(8000.0, args.seconds)
    print(f"2. saturated 1 Mbit/s bus ({fps:,.0f} frames/s for {args.seconds:g} s):")
    print(f"   traffic alone (sender + Notifier)   {100 * base:5.1f} % of one core   (baseline)")
    print(f"   with the drivers decoding           {100 * full:5.1f} % of one core")
    print(f"   drivers' share                      {100 * (full - base):5.1f} % of one core   "
          f"(target < 25 %)")
    for label, load in (("idle bus", None), ("under 8,000 frames/s", 8000.0)):
        lat = latency(args.samples, load)
        print(f"3. frame -> decision latency, {label}: p50 {1e3 * pct(lat, 50):.3f} ms, "
              f"p99 {1e3 * pct(lat, 99):.3f} ms, max {1e3 * max(lat):.3f} ms "
              f"({len(lat)} samples; target p99 < 2 ms)")


if __name__ == "__main__":
    main()
