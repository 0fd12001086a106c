"""The planner's world, compiled: the model of ``sim.world`` as two arrays and numba
functions, for the tens of thousands of skills a plan samples and tries.

A plan is made by simulating: sample skills in the world as estimated, build an empirical
semi-Markov model, solve it, try the plan. In Python most of a plan's cost is the World
stepping from breakpoint to breakpoint, some 30 µs a skill. Here the same steps run
compiled. A scenario (its relevant objects only, as the planner sees it) is packed into one
integer and one float array — conditions as state bitmasks, transitions, rates, drives,
events, each action's variation, the planning state's bins — whose first entries say where
each section starts; the running world is one integer and one float array more. Four
arrays are all a compiled function is handed, so a call costs next to nothing (a tuple of
sixty arrays is counted in and out at every call), and the whole compiles in seconds.

The model is the Python world's, piece for piece: collateral transitions when an action
starts, its own rates during its timed part, its own result at the end, then its ``until``
(failed at its deadline, ``scenario.model.until_patience_s``, as the robot's skill gives up);
levels clipped at their bounds, a depletion failing the action and holding the robot
inactive; memoryless events; drives that grow, saturate, are satisfied and frozen, or are
read off a level; the variation of a run drawn when it begins (its length, whether it fails
by itself, its drain) and a battery that fades per refill. What it leaves out is what the
planner's world never has: drift (the future is not known), faults, and the gauge's exact
sampling instants (a noisy reading is the truth plus a fresh normal, rounded and clipped;
an ``until`` on a gauged level looks at it once a period). ``tests/test_fast_world.py``
holds it to the Python world on the same actions.

Everything is seeded: the same seed gives the same samples and the same checks, on every
run and in every process (numba's generator, seeded at each call).

One module on purpose, longer than the others: numba's cache does not notice a change in
another file that a compiled function uses (a documented limitation of ``cache=True``; the
constants are frozen in), so the packed layout, its kernels and what calls them stay
together — split, an edited constant could leave a stale kernel compiled against the old one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from maggie_hw.decision.abstraction import StateAbstraction
from maggie_hw.scenario.model import Condition, Scenario, Transition
from maggie_hw.vocabulary import secure_time

INF = math.inf
EPS = 1e-9
MAX_PIECES = 100_000              # breakpoints in one skill before the world gives up on it
MAX_KEY = 2 ** 62                 # planning-state keys must fit in an int64
MAX_STATES = 62                   # an object's states must fit in a bitmask

# -- the packed model: section numbers; M[section] is where that section starts in M or P ----
(COUNTS, N_STATES, INITIAL, COND_START, TERM_OBJ, TERM_MASK, TR_START, TR_OBJ, TR_TO, TR_FROM,
 A_OBJ, A_FROM, A_OUT_START, OUT_COND, OUT_STATE, A_COLLATERAL, A_SUCCEEDS, A_SAT_START,
 SAT_DRIVE, A_UNTIL_LEVEL, A_UNIFORM, A_HAS_RATE, D_SENSED, L_RULE_START, RULE_COND, L_HAS_DEP,
 L_DEP_UNLESS, L_DEP_SET, E_WHILE, E_SET, K_OBJECTS, K_DRIVES, K_DRIVE_NEDGES, K_LEVELS,
 K_LEVEL_NEDGES, K_RADIX) = range(36)
INT_SECTIONS = 36
# ... sections of the float array P
(A_DURATION, A_RATES, A_UNTIL_TARGET, A_SPREAD, A_FAIL, A_RATE_SPREAD, A_FAILURE_S, D_WEIGHT,
 D_SATURATION, D_GROWTH, D_SATISFACTION, D_GAIN, D_REFERENCE, D_INITIAL, CONSTANTS, L_INITIAL,
 L_MIN, L_MAX, L_DEFAULT, RULE_RATE, L_DEP_INACTIVE, L_FADE, L_NOISE, L_RESOLUTION, L_PERIOD,
 E_MEAN, K_DRIVE_EDGES, K_LEVEL_EDGES, A_UNTIL_FASTEST) = range(INT_SECTIONS, INT_SECTIONS + 29)
FLOAT_SECTIONS = 29
# ... sections of the running world's float array X
(X_LEVELS, X_GROWN, X_FROZEN, X_DUE, X_CAPACITY, X_RATES, X_GROWTH, X_DRIVES,
 X_READ) = range(INT_SECTIONS + FLOAT_SECTIONS, INT_SECTIONS + FLOAT_SECTIONS + 9)
HEADER = INT_SECTIONS + FLOAT_SECTIONS + 9
# the counts in COUNTS
N_OBJ, N_ACT, N_LEV, N_DRV, N_EVT, N_KOBJ, N_KDRV, N_KLEV, WIDTH = range(9)
IDEAL, SECURE = 0, 1              # in CONSTANTS
# the running world: scalars first in Z (integers) and X (floats)
ACT, STAGE, FAILS, PENDING, STATUS, Z_STATES = range(6)         # Z_STATES: the object states
T, END, FACTOR, SECURE_S, WB, DURATION, NEXT_READ, DEADLINE, X_SCALARS = range(9)
# activity stages and outcomes
NONE, TIMED, UNTIL, INACTIVE, DONE = range(5)
SUCCEEDED, FAILED = 0, 1


def _bitmask(states: Sequence[int] | frozenset[int]) -> int:
    m = 0
    for s in states:
        m |= 1 << s
    return m


class _Packer:
    """Collects the sections; conditions and transition lists are numbered as added."""

    def __init__(self) -> None:
        self.ints: dict[int, list[int]] = {k: [] for k in range(INT_SECTIONS)}
        self.floats: dict[int, list[float]] = {k: [] for k in
                                                range(INT_SECTIONS, INT_SECTIONS + FLOAT_SECTIONS)}
        self.ints[COND_START].append(0)
        self.ints[TR_START].append(0)

    def cond(self, c: Condition) -> int:
        for obj, allowed in c.terms:
            self.ints[TERM_OBJ].append(obj)
            self.ints[TERM_MASK].append(_bitmask(allowed))
        self.ints[COND_START].append(len(self.ints[TERM_OBJ]))
        return len(self.ints[COND_START]) - 2

    def transitions(self, ts: Sequence[Transition]) -> int:
        for tr in ts:
            self.ints[TR_OBJ].append(tr.obj)
            self.ints[TR_TO].append(tr.to)
            self.ints[TR_FROM].append(-1 if tr.from_states is None else _bitmask(tr.from_states))
        self.ints[TR_START].append(len(self.ints[TR_OBJ]))
        return len(self.ints[TR_START]) - 2

    def arrays(self, x_sizes: Sequence[int]) -> tuple[np.ndarray, np.ndarray, int]:
        """(M, P, the length of X): each array its header of section starts, then the sections."""
        head = np.zeros(HEADER, dtype=np.int64)
        ints: list[int] = []
        for k in range(INT_SECTIONS):
            head[k] = HEADER + len(ints)
            ints.extend(self.ints[k])
        floats: list[float] = []
        for k in range(INT_SECTIONS, INT_SECTIONS + FLOAT_SECTIONS):
            head[k] = len(floats)
            floats.extend(self.floats[k])
        at = X_SCALARS
        for k, size in enumerate(x_sizes):
            head[INT_SECTIONS + FLOAT_SECTIONS + k] = at
            at += size
        return (np.concatenate([head, np.array(ints, dtype=np.int64)]),
                np.array(floats + [0.0], dtype=np.float64), at)


def supported(s: Scenario, abstraction: StateAbstraction) -> str | None:
    """Why ``s`` cannot be run compiled (None if it can)."""
    if any(len(o.states) > MAX_STATES for o in s.objects):
        return f"an object has more than {MAX_STATES} states"
    if abstraction.size >= MAX_KEY or abstraction.wb_edges:
        return "its planning states do not fit a 64-bit key"
    if s.drift:
        return "it drifts"
    return None


@dataclass(frozen=True)
class Model:
    """A scenario packed for the compiled world: ``M`` integers, ``P`` floats, and how long
    a running world's float array is."""

    M: np.ndarray
    P: np.ndarray
    x_size: int


def build(s: Scenario, abstraction: StateAbstraction) -> Model:
    """``s`` (the planner's world: its relevant objects, no drift) packed, its planning
    states keyed as ``abstraction`` keys them."""
    why = supported(s, abstraction)
    if why is not None:
        raise ValueError(f"{s.name} cannot be planned compiled: {why}")
    p = _Packer()
    i, f = p.ints, p.floats
    nl, nd = len(s.levels), len(s.drives)
    parts = abstraction.drives + abstraction.levels
    width = max([len(e) for _, e in parts] + [1])
    i[COUNTS].extend([len(s.objects), len(s.actions), nl, nd, len(s.events), len(abstraction.objects),
                      len(abstraction.drives), len(abstraction.levels), width])
    i[N_STATES].extend(len(o.states) for o in s.objects)
    i[INITIAL].extend(o.initial for o in s.objects)
    i[A_OUT_START].append(0)
    i[A_SAT_START].append(0)
    for a in s.actions:
        rates = dict(a.level_rates)
        i[A_OBJ].append(a.obj)
        i[A_FROM].append(_bitmask(a.from_states))
        for branch in a.outcomes:
            i[OUT_COND].append(p.cond(branch.when))
            i[OUT_STATE].append(branch.state)
        i[A_OUT_START].append(len(i[OUT_COND]))
        i[A_COLLATERAL].append(p.transitions(a.collateral))
        i[A_SUCCEEDS].append(p.cond(a.succeeds_if))
        i[SAT_DRIVE].extend(a.satisfies)
        i[A_SAT_START].append(len(i[SAT_DRIVE]))
        i[A_UNTIL_LEVEL].append(-1 if a.until is None else a.until.level)
        i[A_UNIFORM].append(int(a.variation.law == "uniform"))
        i[A_HAS_RATE].extend(int(li in rates) for li in range(nl))
        f[A_DURATION].append(a.duration_s)
        f[A_RATES].extend(rates.get(li, 0.0) for li in range(nl))
        f[A_UNTIL_TARGET].append(0.0 if a.until is None else a.until.at_least)
        # the until level's fastest rate: its deadline's measure (until_patience_s)
        waited = None if a.until is None else s.levels[a.until.level]
        f[A_UNTIL_FASTEST].append(0.0 if waited is None else max(
            [r.rate_per_s for r in waited.rates] + [waited.default_rate_per_s]))
        v = a.variation
        f[A_SPREAD].append(v.spread)
        f[A_FAIL].append(v.failure_probability)
        f[A_RATE_SPREAD].append(v.rate_spread)
        f[A_FAILURE_S].append(-1.0 if v.failure_s is None else v.failure_s)
    for d in s.drives:
        i[D_SENSED].append(-1 if d.sensed is None else d.sensed.level)
        f[D_WEIGHT].append(d.weight)
        f[D_SATURATION].append(d.saturation)
        f[D_GROWTH].append(d.growth_per_s)
        f[D_SATISFACTION].append(d.satisfaction_s)
        f[D_GAIN].append(0.0 if d.sensed is None else d.sensed.gain)
        f[D_REFERENCE].append(0.0 if d.sensed is None else d.sensed.reference)
        f[D_INITIAL].append(d.initial)
    f[CONSTANTS].extend([float(s.wellbeing_ideal), float(s.secure)])
    i[L_RULE_START].append(0)
    for lv in s.levels:
        for r in lv.rates:
            i[RULE_COND].append(p.cond(r.when))
            f[RULE_RATE].append(r.rate_per_s)
        i[L_RULE_START].append(len(i[RULE_COND]))
        dep = lv.depletion
        i[L_HAS_DEP].append(int(dep is not None))
        i[L_DEP_UNLESS].append(p.cond(dep.unless if dep is not None else Condition()))
        i[L_DEP_SET].append(p.transitions(dep.transitions if dep is not None else ()))
        f[L_DEP_INACTIVE].append(0.0 if dep is None else dep.inactive_s)
        f[L_INITIAL].append(lv.initial)
        f[L_MIN].append(lv.minimum)
        f[L_MAX].append(lv.maximum)
        f[L_DEFAULT].append(lv.default_rate_per_s)
        f[L_FADE].append(lv.fade_per_cycle)
        g = lv.reading
        f[L_NOISE].append(0.0 if g is None else g.noise)
        f[L_RESOLUTION].append(0.0 if g is None else g.resolution)
        f[L_PERIOD].append(1.0 if g is None else g.period_s)
    for ev in s.events:
        i[E_WHILE].append(p.cond(ev.while_))
        i[E_SET].append(p.transitions(ev.transitions))
        f[E_MEAN].append(ev.mean_s)
    i[K_OBJECTS].extend(abstraction.objects)
    i[K_RADIX].extend(abstraction.radix)
    for index, nedges, edges, chosen in ((K_DRIVES, K_DRIVE_NEDGES, K_DRIVE_EDGES, abstraction.drives),
                                         (K_LEVELS, K_LEVEL_NEDGES, K_LEVEL_EDGES, abstraction.levels)):
        for which, e in chosen:
            i[index].append(which)
            i[nedges].append(len(e))
            f[edges].extend([*e, *([INF] * (width - len(e)))])
    m, pf, x_size = p.arrays([nl, nd, nd, len(s.events), nl, nl, nd, nd, nl])
    return Model(m, pf, x_size)


# -- the compiled world ----------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def _holds(M, c, Z):
    """Whether condition ``c`` holds in the world's object states."""
    start = M[COND_START]
    for k in range(M[start + c], M[start + c + 1]):
        if not (M[M[TERM_MASK] + k] >> Z[Z_STATES + M[M[TERM_OBJ] + k]]) & 1:
            return False
    return True


@njit(cache=True, error_model="numpy")
def _schedule_events(M, P, Z, X):
    """Memoryless events: a due time drawn when a condition starts holding, dropped when not."""
    due = M[X_DUE]
    for e in range(M[M[COUNTS] + N_EVT]):
        if _holds(M, M[M[E_WHILE] + e], Z):
            if X[due + e] == INF:
                X[due + e] = X[T] + np.random.exponential(P[M[E_MEAN] + e])
        else:
            X[due + e] = INF


@njit(cache=True, error_model="numpy")
def _apply(M, P, Z, X, lst):
    """Transition list ``lst``, then the events it starts or stops."""
    for k in range(M[M[TR_START] + lst], M[M[TR_START] + lst + 1]):
        frm = M[M[TR_FROM] + k]
        at = Z_STATES + M[M[TR_OBJ] + k]
        if frm < 0 or (frm >> Z[at]) & 1:
            Z[at] = M[M[TR_TO] + k]
    _schedule_events(M, P, Z, X)


@njit(cache=True, error_model="numpy")
def _drive_values(M, P, X, levels):
    """Every drive's value into X_DRIVES, the sensed ones read off X[levels + i]."""
    nd = M[M[COUNTS] + N_DRV]
    for d in range(nd):
        lv = M[M[D_SENSED] + d]
        if lv < 0:
            X[M[X_DRIVES] + d] = X[M[X_GROWN] + d]
        else:
            raw = P[M[D_GAIN] + d] * (P[M[D_REFERENCE] + d] - X[levels + lv])
            X[M[X_DRIVES] + d] = min(max(raw, 0.0), P[M[D_SATURATION] + d])


@njit(cache=True, error_model="numpy")
def _wellbeing(M, P, X):
    w = P[M[CONSTANTS] + IDEAL]
    for d in range(M[M[COUNTS] + N_DRV]):
        w -= P[M[D_WEIGHT] + d] * X[M[X_DRIVES] + d]
    return w


_secure_time = njit(cache=True, error_model="numpy")(secure_time)      # the Python world's, compiled


@njit(cache=True, error_model="numpy")
def _level_rates(M, P, Z, X):
    """Each level's rate now into X_RATES: its rule or default, the running action's own
    during its timed part (times this run's factor), a faded level draining faster."""
    nl = M[M[COUNTS] + N_LEV]
    act = Z[ACT]
    timed = Z[STAGE] == TIMED and act >= 0
    for i in range(nl):
        r = P[M[L_DEFAULT] + i]
        for k in range(M[M[L_RULE_START] + i], M[M[L_RULE_START] + i + 1]):
            if _holds(M, M[M[RULE_COND] + k], Z):
                r = P[M[RULE_RATE] + k]
                break
        if timed and M[M[A_HAS_RATE] + act * nl + i]:
            r = P[M[A_RATES] + act * nl + i] * X[FACTOR]
        cap = X[M[X_CAPACITY] + i]
        if r < 0 and cap != 1.0:
            r /= cap
        X[M[X_RATES] + i] = r


@njit(cache=True, error_model="numpy")
def _read(M, P, i, level):
    """What a gauge on level ``i`` reads when it is ``level`` (the truth where there is none)."""
    noise = P[M[L_NOISE] + i]
    if noise <= 0:
        return level
    x = level + noise * np.random.standard_normal()
    res = P[M[L_RESOLUTION] + i]
    if res > 0:
        x = math.floor(x / res + 0.5) * res
    return min(max(x, P[M[L_MIN] + i]), P[M[L_MAX] + i])


@njit(cache=True, error_model="numpy")
def _lognormal_factor(cv):
    s2 = math.log1p(cv * cv)
    return math.exp(math.sqrt(s2) * np.random.standard_normal() - s2 / 2)


@njit(cache=True, error_model="numpy")
def reset(M, P, Z, X):
    """The world at its start."""
    c0 = M[COUNTS]
    Z[:] = 0
    X[:] = 0.0
    Z[ACT] = -1
    for o in range(M[c0 + N_OBJ]):
        Z[Z_STATES + o] = M[M[INITIAL] + o]
    for i in range(M[c0 + N_LEV]):
        X[M[X_LEVELS] + i] = P[M[L_INITIAL] + i]
        X[M[X_CAPACITY] + i] = 1.0
    for d in range(M[c0 + N_DRV]):
        X[M[X_GROWN] + d] = P[M[D_INITIAL] + d]
    for e in range(M[c0 + N_EVT]):
        X[M[X_DUE] + e] = INF
    _schedule_events(M, P, Z, X)


@njit(cache=True, error_model="numpy")
def _begin(M, P, Z, X, a):
    """Start action ``a`` (feasible): this run's variation drawn, its collateral transitions."""
    fail_p = P[M[A_FAIL] + a]
    fails = fail_p > 0 and np.random.random() < fail_p
    factor = 1.0
    spread = P[M[A_SPREAD] + a]
    if spread > 0:
        if M[M[A_UNIFORM] + a]:
            factor = 1.0 + math.sqrt(3.0) * spread * (2.0 * np.random.random() - 1.0)
        else:
            factor = _lognormal_factor(spread)
    rate_factor = 1.0
    if P[M[A_RATE_SPREAD] + a] > 0:
        rate_factor = _lognormal_factor(P[M[A_RATE_SPREAD] + a])
    timed = P[M[A_DURATION] + a] * factor
    if fails and P[M[A_FAILURE_S] + a] >= 0:
        timed = P[M[A_FAILURE_S] + a]
    Z[ACT] = a
    Z[STAGE] = TIMED
    Z[FAILS] = 1 if fails else 0
    Z[PENDING] = 1
    X[END] = X[T] + timed
    X[FACTOR] = rate_factor
    X[NEXT_READ] = X[T]
    X[DEADLINE] = INF
    li = M[M[A_UNTIL_LEVEL] + a]
    if li >= 0:                         # scenario.model.until_patience_s, of the level now
        fastest = P[M[A_UNTIL_FASTEST] + a]
        gap = P[M[A_UNTIL_TARGET] + a] - math.floor(X[M[X_LEVELS] + li])
        expected = gap / fastest if fastest > 0 else 0.0
        X[DEADLINE] = X[T] + 3.0 * P[M[A_DURATION] + a] + 1.5 * expected + 60.0
    if fails:                           # nothing of it happens: only its time and its rates
        _schedule_events(M, P, Z, X)
    else:
        _apply(M, P, Z, X, M[M[A_COLLATERAL] + a])


@njit(cache=True, error_model="numpy")
def _complete(M, P, Z, X):
    """The running action ends: it succeeded if its success condition held at the end of
    its timed part (and satisfies its drives), else it failed."""
    a = Z[ACT]
    if Z[PENDING]:
        for k in range(M[M[A_SAT_START] + a], M[M[A_SAT_START] + a + 1]):
            d = M[M[SAT_DRIVE] + k]
            X[M[X_GROWN] + d] = 0.0
            X[M[X_FROZEN] + d] = X[T] + P[M[D_SATISFACTION] + d]
        Z[STATUS] = SUCCEEDED
    else:
        Z[STATUS] = FAILED
    Z[STAGE] = DONE


@njit(cache=True, error_model="numpy")
def _horizon(M, P, Z, X):
    """Time to the next breakpoint; -1 when the running action waits for a level no rate
    moves towards and nothing else is due (it can only fail). Leaves the level rates and the
    drives' growth in X."""
    c0 = M[COUNTS]
    nl, nd, ne = M[c0 + N_LEV], M[c0 + N_DRV], M[c0 + N_EVT]
    t = X[T]
    stage = Z[STAGE]
    act = Z[ACT]
    h = INF
    if stage in (TIMED, INACTIVE):
        h = X[END] - t
    for e in range(ne):
        h = min(h, X[M[X_DUE] + e] - t)
    _level_rates(M, P, Z, X)
    xl, xr = M[X_LEVELS], M[X_RATES]
    for i in range(nl):
        r, x = X[xr + i], X[xl + i]
        if r < 0 and x > P[M[L_MIN] + i]:
            h = min(h, (x - P[M[L_MIN] + i]) / -r)
        elif r > 0 and x < P[M[L_MAX] + i]:
            h = min(h, (P[M[L_MAX] + i] - x) / r)
    if stage == UNTIL:
        li = M[M[A_UNTIL_LEVEL] + act]
        r = X[xr + li]
        h = min(h, max(X[DEADLINE] - t, 0.0))  # it has failed by then, whatever the level does
        if P[M[L_NOISE] + li] > 0:          # the gauge is looked at once a period
            h = min(h, max(X[NEXT_READ] - t, 0.0))
        elif r > 0:
            h = min(h, (P[M[A_UNTIL_TARGET] + act] - X[xl + li]) / r)
    for d in range(nd):                     # a sensed drive's clipping starts or ends
        lv = M[M[D_SENSED] + d]
        if lv >= 0:
            r, x = X[xr + lv], X[xl + lv]
            ref = P[M[D_REFERENCE] + d]
            for k in (ref, ref - P[M[D_SATURATION] + d] / P[M[D_GAIN] + d]):
                if (r < 0 and x > k + EPS) or (r > 0 and x < k - EPS):
                    h = min(h, (k - x) / r)
    xg, xf = M[X_GROWN], M[X_FROZEN]
    for d in range(nd):
        sat = P[M[D_SATURATION] + d]
        grows = (M[M[D_SENSED] + d] < 0 and P[M[D_GROWTH] + d] > 0 and t >= X[xf + d] - EPS
                 and X[xg + d] < sat)
        g = P[M[D_GROWTH] + d] if grows else 0.0
        X[M[X_GROWTH] + d] = g
        if g > 0:
            h = min(h, (sat - X[xg + d]) / g)
        elif t < X[xf + d] - EPS:
            h = min(h, X[xf + d] - t)
    return h


@njit(cache=True, error_model="numpy")
def _piece(M, P, Z, X, h):
    """Integrate a linear piece of length ``h``: the levels (a refill to the top fading the
    capacity), the drives, the metrics."""
    c0 = M[COUNTS]
    nl, nd = M[c0 + N_LEV], M[c0 + N_DRV]
    xl, xr, xg, xgr = M[X_LEVELS], M[X_RATES], M[X_GROWN], M[X_GROWTH]
    _drive_values(M, P, X, xl)
    w0 = _wellbeing(M, P, X)
    for i in range(nl):
        before = X[xl + i]
        top = P[M[L_MAX] + i]
        x = min(max(before + X[xr + i] * h, P[M[L_MIN] + i]), top)
        X[xl + i] = x
        fade = P[M[L_FADE] + i]
        if fade > 0 and X[xr + i] > 0 and before < top <= x:
            X[M[X_CAPACITY] + i] *= 1.0 - fade
    for d in range(nd):
        g = X[xgr + d]
        if g > 0:
            X[xg + d] = min(X[xg + d] + g * h, P[M[D_SATURATION] + d])
    X[T] += h
    _drive_values(M, P, X, xl)
    w1 = _wellbeing(M, P, X)
    X[DURATION] += h
    X[WB] += 0.5 * (w0 + w1) * h
    X[SECURE_S] += _secure_time(w0, w1, h, P[M[CONSTANTS] + SECURE])


@njit(cache=True, error_model="numpy")
def _breakpoint(M, P, Z, X):
    """Whatever happens now: events, a depletion, the end of a stage. True when the running
    action has ended."""
    c0 = M[COUNTS]
    nl, ne = M[c0 + N_LEV], M[c0 + N_EVT]
    t = X[T]
    for e in range(ne):
        if X[M[X_DUE] + e] <= t + EPS:
            X[M[X_DUE] + e] = INF
            _apply(M, P, Z, X, M[M[E_SET] + e])
    for i in range(nl):
        if (M[M[L_HAS_DEP] + i] and X[M[X_LEVELS] + i] <= P[M[L_MIN] + i] + EPS
                and not _holds(M, M[M[L_DEP_UNLESS] + i], Z) and Z[STAGE] != INACTIVE):
            Z[STATUS] = FAILED
            Z[STAGE] = INACTIVE
            X[END] = t + P[M[L_DEP_INACTIVE] + i]
            _apply(M, P, Z, X, M[M[L_DEP_SET] + i])
    act = Z[ACT]
    if Z[STAGE] == INACTIVE:
        if t >= X[END] - EPS:
            Z[STAGE] = DONE
            return True
        return False
    if Z[STAGE] == TIMED and t >= X[END] - EPS:
        if Z[FAILS]:
            Z[STATUS] = FAILED
            Z[STAGE] = DONE
            return True
        Z[PENDING] = 1 if _holds(M, M[M[A_SUCCEEDS] + act], Z) else 0
        for k in range(M[M[A_OUT_START] + act], M[M[A_OUT_START] + act + 1]):
            if _holds(M, M[M[OUT_COND] + k], Z):
                Z[Z_STATES + M[M[A_OBJ] + act]] = M[M[OUT_STATE] + k]
                break
        _schedule_events(M, P, Z, X)
        if M[M[A_UNTIL_LEVEL] + act] < 0:
            _complete(M, P, Z, X)
            return True
        Z[STAGE] = UNTIL
        X[NEXT_READ] = t
    if Z[STAGE] == UNTIL:
        li = M[M[A_UNTIL_LEVEL] + act]
        target = P[M[A_UNTIL_TARGET] + act] - EPS
        if P[M[L_NOISE] + li] > 0:
            if t >= X[NEXT_READ] - EPS:
                X[NEXT_READ] = t + P[M[L_PERIOD] + li]
                if _read(M, P, li, X[M[X_LEVELS] + li]) >= target:
                    _complete(M, P, Z, X)
                    return True
        elif X[M[X_LEVELS] + li] >= target:
            _complete(M, P, Z, X)
            return True
        if t >= X[DEADLINE] - EPS:          # "deadline passed": failed, its drives not satisfied
            Z[STATUS] = FAILED
            Z[STAGE] = DONE
            return True
    return False


@njit(cache=True, error_model="numpy")
def run(M, P, Z, X, a):
    """Run action ``a`` (feasible) to its end, piece by piece; its status."""
    _begin(M, P, Z, X, a)
    for _ in range(MAX_PIECES):
        h = _horizon(M, P, Z, X)
        if h < 0 or h == INF:               # waits for what nothing moves: it fails
            Z[STATUS] = FAILED
            Z[STAGE] = DONE
            break
        _piece(M, P, Z, X, h)
        if _breakpoint(M, P, Z, X):
            break
    else:
        Z[STATUS] = FAILED
        Z[STAGE] = DONE
    return Z[STATUS]


@njit(cache=True, error_model="numpy")
def key(M, P, Z, X):
    """The planning state of what the robot observes now (levels as its gauges read them)."""
    c0 = M[COUNTS]
    nl, nkd, nkl, width = M[c0 + N_LEV], M[c0 + N_KDRV], M[c0 + N_KLEV], M[c0 + WIDTH]
    xl, xread = M[X_LEVELS], M[X_READ]
    for i in range(nl):
        X[xread + i] = _read(M, P, i, X[xl + i])
    _drive_values(M, P, X, xread)
    k = 0
    r = 0
    for j in range(M[c0 + N_KOBJ]):
        k = k * M[M[K_RADIX] + r] + Z[Z_STATES + M[M[K_OBJECTS] + j]]
        r += 1
    for j in range(nkd):
        x = X[M[X_DRIVES] + M[M[K_DRIVES] + j]]
        b = 0
        while b < M[M[K_DRIVE_NEDGES] + j] and P[M[K_DRIVE_EDGES] + j * width + b] <= x:
            b += 1
        k = k * M[M[K_RADIX] + r] + b
        r += 1
    for j in range(nkl):
        x = X[xread + M[M[K_LEVELS] + j]]
        b = 0
        while b < M[M[K_LEVEL_NEDGES] + j] and P[M[K_LEVEL_EDGES] + j * width + b] <= x:
            b += 1
        k = k * M[M[K_RADIX] + r] + b
        r += 1
    return k


@njit(cache=True, error_model="numpy")
def _choose(M, Z, plan_keys, plan_q, key, epsilon, feasible):
    """The plan's best feasible action in planning state ``key``: one at random with
    probability ``epsilon``, or where the plan has no value there."""
    n = 0
    for a in range(M[M[COUNTS] + N_ACT]):
        if (M[M[A_FROM] + a] >> Z[Z_STATES + M[M[A_OBJ] + a]]) & 1:
            feasible[n] = a
            n += 1
    if len(plan_keys) and (epsilon <= 0 or np.random.random() >= epsilon):
        row = np.searchsorted(plan_keys, key)
        if row < len(plan_keys) and plan_keys[row] == key:
            best, best_q = -1, -INF
            for j in range(n):
                q = plan_q[row, feasible[j]]
                if q > best_q:
                    best, best_q = feasible[j], q
            if best >= 0:
                return best
    return feasible[np.random.randint(n)]


@njit(cache=True, error_model="numpy")
def _samples(M, P, Z, X, seed, decisions, plan_keys, plan_q, epsilon, wb_weight):
    np.random.seed(seed)
    reset(M, P, Z, X)
    s = np.empty(decisions, dtype=np.int64)
    a_ = np.empty(decisions, dtype=np.int64)
    r = np.empty(decisions)
    tau = np.empty(decisions)
    s2 = np.empty(decisions, dtype=np.int64)
    feasible = np.empty(M[M[COUNTS] + N_ACT], dtype=np.int64)
    k = key(M, P, Z, X)
    for i in range(decisions):
        a = _choose(M, Z, plan_keys, plan_q, k, epsilon, feasible)
        secure, wb, t0 = X[SECURE_S], X[WB], X[T]
        run(M, P, Z, X, a)
        k2 = key(M, P, Z, X)
        s[i], a_[i], s2[i] = k, a, k2
        r[i] = (X[SECURE_S] - secure) + wb_weight * (X[WB] - wb)
        tau[i] = X[T] - t0
        k = k2
    return s, a_, r, tau, s2


@njit(cache=True, error_model="numpy")
def _check(M, P, Z, X, seed, hours, plan_keys, plan_q):
    np.random.seed(seed)
    reset(M, P, Z, X)
    feasible = np.empty(M[M[COUNTS] + N_ACT], dtype=np.int64)
    end = hours * 3600.0
    while X[T] < end:
        a = _choose(M, Z, plan_keys, plan_q, key(M, P, Z, X), 0.0, feasible)
        run(M, P, Z, X, a)
    return X[SECURE_S] / X[DURATION] if X[DURATION] > 0 else 0.0


@njit(cache=True, error_model="numpy")
def _replay(M, P, Z, X, seed, actions):
    np.random.seed(seed)
    reset(M, P, Z, X)
    n = len(actions)
    keys = np.empty(n + 1, dtype=np.int64)
    out = np.empty((n + 1, 3))
    status = np.empty(n, dtype=np.int64)
    keys[0] = key(M, P, Z, X)
    out[0, 0], out[0, 1], out[0, 2] = X[T], X[SECURE_S], X[WB]
    for i in range(n):
        status[i] = run(M, P, Z, X, actions[i])
        keys[i + 1] = key(M, P, Z, X)
        out[i + 1, 0], out[i + 1, 1], out[i + 1, 2] = X[T], X[SECURE_S], X[WB]
    return keys, out, status


class FastWorld:
    """One compiled world of a scenario (the planner's), for sampling and trying plans."""

    def __init__(self, scenario: Scenario, abstraction: StateAbstraction) -> None:
        self.model = build(scenario, abstraction)
        self.Z = np.zeros(Z_STATES + len(scenario.objects), dtype=np.int64)
        self.X = np.zeros(self.model.x_size)

    def samples(self, seed: int, decisions: int, plan: Any, epsilon: float,
                wellbeing_weight: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(state keys, actions, rewards, lengths, next keys) of ``decisions`` skills from the
        start: at random (``plan`` None), or greedily on ``plan`` (random at ``epsilon``)."""
        keys, q = plan_arrays(plan, int(self.model.M[self.model.M[COUNTS] + N_ACT]))
        m = self.model
        return _samples(m.M, m.P, self.Z, self.X, seed, decisions, keys, q, epsilon, wellbeing_weight)

    def replay(self, seed: int, actions: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run ``actions`` (each feasible when it comes) from the start: the planning state
        before the first and after each, (time, secure seconds, integral of Wb) at the same
        points, and each action's status (0 succeeded, 1 failed)."""
        m = self.model
        return _replay(m.M, m.P, self.Z, self.X, seed, np.asarray(actions, dtype=np.int64))

    def check(self, seed: int, hours: float, plan: Any) -> float:
        """The secure fraction of ``plan``, greedy, over ``hours`` from the start."""
        m = self.model
        keys, q = plan_arrays(plan, int(m.M[m.M[COUNTS] + N_ACT]))
        return float(_check(m.M, m.P, self.Z, self.X, seed, hours, keys, q))


def plan_arrays(plan: Any, actions: int) -> tuple[np.ndarray, np.ndarray]:
    """A plan's keys in increasing order and its rows of values in that order (kept on the
    plan: it is tried many times)."""
    if plan is None or not plan.index:
        return np.zeros(0, dtype=np.int64), np.zeros((0, actions))
    cached = getattr(plan, "_compiled", None)
    if cached is not None:
        return cached
    keys = np.array(sorted(plan.index), dtype=np.int64)
    rows = np.array([plan.index[int(k)] for k in keys], dtype=np.int64)
    arrays = (keys, np.ascontiguousarray(plan.q[rows]))
    plan._compiled = arrays
    return arrays


def compile_now() -> float:
    """Compile every function (into numba's cache beside this file, or the user's cache where
    that is read-only) by planning a little in the lab: what ``make`` does once at install,
    so that no run pays for it. The seconds it took."""
    import time

    from maggie_hw.scenario import load_scenario

    start = time.perf_counter()
    lab = load_scenario("lab")
    abstraction = StateAbstraction(lab, lab.personality.model_based.level_bins)
    world = FastWorld(lab, abstraction)
    world.samples(0, 10, None, 1.0, 0.0)
    world.check(0, 0.01, None)
    world.replay(0, [0])
    return time.perf_counter() - start
