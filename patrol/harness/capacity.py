"""How many vehicles this machine can fly in real time: a check before a run starts.

``patrol up`` runs one onboard process per vehicle plus sim, planner and
recorder, each stepping at control_rate x speed-up steps per second of wall
time. A run the machine cannot keep up with does not fail loudly: sim time
slows, poses go stale, UAVs hold (the issue's 1000-UAV scenario just hung).
So it is refused before it starts, with the limit.

The model (per second of wall time, R = control_rate x speed-up):

    cpu [core s / s] = n R (STEP_COST + (n - 1) PEER_COST)

``STEP_COST``: all processes' CPU per vehicle step, measured with
``/usr/bin/time -f "%U %S %e" patrol up --duration 120 --speedup 10`` on the
2-core development machine: 4.1 CPU s for 2 x 1200 steps, of which ~2.4 s
is the six interpreters' start-up, so ~0.7 ms a vehicle step. ``PEER_COST``:
each onboard decodes every peer's pose each step (~10 us a pose with its
Zenoh delivery). A run may use ``BUDGET`` of the cores; every process also
needs ``PROCESS_MB`` of memory.
"""

from __future__ import annotations

import os

STEP_COST = 0.7e-3  # [CPU s] per vehicle step, all processes (module docstring)
PEER_COST = 10e-6  # [CPU s] per peer pose decoded by an onboard
BUDGET = 0.7  # share of the machine's cores a run may use
PROCESS_MB = 80.0  # [MB] resident memory of one process (Python, Zenoh, numpy)


def cpu_need(n: int, rate: float) -> float:
    """[cores] the processes of an n-vehicle run at `rate` steps/s of wall time need."""
    return n * rate * (STEP_COST + (n - 1) * PEER_COST)


def max_vehicles(rate: float, cores: int | None = None, memory_mb: float | None = None) -> int:
    """The most vehicles that fit the CPU budget and memory at `rate` steps/s of wall time."""
    cores = cores or os.cpu_count() or 1
    if memory_mb is None:
        memory_mb = _memory_mb()
    n = 0
    while cpu_need(n + 1, rate) <= BUDGET * cores and (n + 4) * PROCESS_MB <= memory_mb:
        n += 1
    return n


def check_realtime(n: int, control_rate: float, speedup: float) -> str | None:
    """None if n vehicles can run at control_rate x speedup here, else a one-line reason."""
    rate = control_rate * speedup
    limit = max_vehicles(rate)
    if n <= limit:
        return None
    cores = os.cpu_count() or 1
    return (
        f"{n} vehicles at {control_rate:g} Hz x speed-up {speedup:g} need about "
        f"{cpu_need(n, rate):.1f} cores; this machine ({cores} cores) runs at most {limit} "
        "(lower the speed-up or the vehicle count)"
    )


def _memory_mb() -> float:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 4096.0


# ``patrol simulate`` runs every core in one process, as fast as it can: the planner's
# conflict monitor and every onboard look at every pair each step, ~8 us a pair
# (measured: 50 UAVs 13.7 ms a step, 100 UAVs 83 ms a step, `patrol simulate` on the
# development machine). A run estimated past SIMULATE_LIMIT is refused with the limit.
PAIR_COST = 8e-6  # [s] per (vehicle, vehicle) pair per step
SIMULATE_LIMIT = 3600.0  # [s] of wall time


def simulate_estimate(n: int, steps: int) -> float:
    """[s] of wall time an in-process run of n vehicles over `steps` steps takes here, about."""
    return steps * (n * STEP_COST / 10.0 + n * n * PAIR_COST)


def check_simulate(n: int, steps: int) -> str | None:
    est = simulate_estimate(n, steps)
    if est <= SIMULATE_LIMIT:
        return None
    limit = n
    while limit > 1 and simulate_estimate(limit, steps) > SIMULATE_LIMIT:
        limit -= 1
    return (
        f"{n} vehicles for {steps} steps would take about {est / 3600.0:.1f} h in one process "
        f"(every pair, every step); at most {limit} vehicles finish within "
        f"{SIMULATE_LIMIT / 3600.0:g} h (shorten --duration or fly fewer)"
    )
