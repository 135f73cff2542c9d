"""Why a plan failed (``verify.failure_cause``) on hand-made rollout records: the raw
per-cycle flags go through the real rules (``rollout.transition_outcome``, then
``verify.plan_outcome`` on a hand-made terrain), so each case's verdict is the library's own;
no MJX rollout, no controller."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxplan import rollout as rollout_lib
from mjxplan import terrain as terrain_lib
from mjxplan import verify as verify_lib
from mjxplan.search import tree

CFG = verify_lib.default_verify_config("jump")
T, S = 3, CFG.rollout.settle_cycles          # transitions, settle cycles
SIDE = 0.07
CAUSE = {name: i for i, name in enumerate(verify_lib.CAUSES)}


def _terrain() -> terrain_lib.Terrain:
    """Four rows (one per foot) of 4 columns of 7 cm stones, 0.18 m apart; column 0 the
    start, column 3 the goal; stone index = column * 4 + foot."""
    centers = np.array([[0.18 * c, 0.14 * (1.5 - j), 0.2] for c in range(4) for j in range(4)],
                       np.float32)
    return terrain_lib.Terrain(centers=jnp.asarray(centers), sides=jnp.full(16, SIDE),
                               present=jnp.ones(16, bool), start=jnp.arange(4),
                               goal=jnp.arange(12, 16), ground=jnp.zeros(()))


TERRAIN = _terrain()
CENTERS = np.asarray(TERRAIN.centers).reshape(4, 4, 3)          # [column, foot, 3]


def _case(achieved=None, lifted=None, collision=(), fallen=(), nonfinite=(), bad_plan=(),
          settle_feet=None, columns=(1, 2, 3), num_active=T) -> verify_lib.Verification:
    """One plant's verification of a plan walking every foot one column per transition
    (``columns``: each transition's target column), all clean unless told: ``collision``,
    ``fallen``, ``nonfinite``: cycle indices (0..T + S - 1, settle cycles after the last
    active transition) with that flag; ``bad_plan``: transitions with non-finite targets;
    ``achieved``/``lifted``/``settle_feet``: functions editing copies of the clean arrays."""
    targets = CENTERS[list(columns)].copy()                               # [T, 4, 3]
    ach = targets.copy() if achieved is None else achieved(targets.copy())
    lift = ach.copy() if lifted is None else lifted(ach.copy())
    flags = {}
    for name, cycles in (("collision", collision), ("fallen", fallen), ("nonfinite", nonfinite)):
        f = np.zeros(T + S, bool)
        f[list(cycles)] = True
        flags[name] = jnp.asarray(f)
    bad = np.zeros(T, bool)
    bad[list(bad_plan)] = True
    err_h, slip, col, fall, nan, success = rollout_lib.transition_outcome(
        CFG.rollout, jnp.asarray(targets), jnp.asarray(ach), jnp.asarray(lift),
        flags["collision"], flags["fallen"], flags["nonfinite"], jnp.asarray(bad),
        num_active=num_active)
    goal = np.broadcast_to(CENTERS[3], (S, 4, 3)).copy()
    clean = ~(flags["collision"] | flags["fallen"] | flags["nonfinite"])
    tr = rollout_lib.Transitions(
        state_before=None, state_after=None, feet_before=jnp.zeros((T, 4, 3)),
        targets=jnp.asarray(targets), commanded=jnp.asarray(targets),
        achieved=jnp.asarray(ach), contact_error=err_h, slip=slip, collision=col,
        fallen=fall, nonfinite=nan, success=success,
        peak_torque_ratio=jnp.zeros((T, 4, 3)), reset=jnp.zeros(T, bool),
        active=jnp.arange(T) < num_active,
        settle_feet=jnp.asarray(goal if settle_feet is None else settle_feet(goal)),
        settle_ok=jax.lax.dynamic_slice_in_dim(clean, num_active, S))
    return verify_lib.plan_outcome(CFG, TERRAIN, tr)


def _shift(t, foot, dx=0.0, dz=0.0):
    def edit(a):
        a[t, foot, 0] += dx
        a[t, foot, 2] += dz
        return a
    return edit


def _settle_off(a):
    a[1, 0, 0] += 0.05                        # FL off its goal stone at the second check
    return a


#: (name, case kwargs, expected cause, expected transition)
CASES = [
    ("clean", {}, "ok", -1),
    ("collision", dict(collision=[1]), "collision", 1),
    ("fall, then a collision", dict(fallen=[1], collision=[2]), "fall", 1),
    ("fall and collision in one cycle", dict(fallen=[1], collision=[1]), "collision", 1),
    ("nan", dict(nonfinite=[0]), "nonfinite", 0),
    ("foot 9 cm below its target", dict(achieved=_shift(1, 2, dz=-0.09)), "contact_error", 1),
    ("foot 8.5 cm beside its target", dict(achieved=_shift(0, 1, dx=0.085)),
     "contact_error", 0),
    ("slip 3 cm", dict(lifted=_shift(1, 0, dx=0.03)), "slip", 1),
    ("slip on the goal", dict(lifted=_shift(2, 3, dx=0.03)), "slip", 2),
    ("foot 5 cm off its stone", dict(achieved=_shift(1, 0, dx=0.05)), "off_top", 1),
    ("foot off the goal stone", dict(achieved=_shift(2, 0, dx=-0.05)), "off_top", 2),
    ("collision while settling", dict(collision=[T + 1]), "settle", -1),
    ("fall while settling", dict(fallen=[T]), "settle", -1),
    ("foot leaves the goal", dict(settle_feet=_settle_off), "goal_not_held", -1),
    ("plan stops short of the goal", dict(columns=(1, 2, 2)), "goal_not_held", -1),
    ("non-finite target", dict(bad_plan=[1]), "other", 1),
    ("inactive transitions ignored", dict(columns=(1, 3, 0), num_active=2,
                                          achieved=_shift(2, 0, dx=0.3)), "ok", -1),
    ("inactive: settle after transition 1", dict(columns=(1, 3, 0), num_active=2,
                                                 collision=[3]), "settle", -1),
]


@pytest.mark.parametrize("name,kwargs,cause,where", CASES, ids=[c[0] for c in CASES])
def test_each_rule_has_its_cause(name, kwargs, cause, where):
    v = _case(**kwargs)
    code, t = verify_lib.failure_cause(CFG, v)
    assert (verify_lib.CAUSES[int(code)], int(t)) == (cause, where)
    assert bool(v.success) == (int(code) == 0)                      # ok exactly when success
    assert code.dtype == jnp.int32 and t.dtype == jnp.int32 and code.shape == ()


def _batch():
    vs = [_case(**kw) for _, kw, _, _ in CASES]
    return jax.tree.map(lambda *x: jnp.stack(x), *vs)


def test_failure_cause_jits_vmaps_and_takes_leading_dims():
    v = _batch()
    want_code = [CAUSE[c] for _, _, c, _ in CASES]
    want_t = [w for _, _, _, w in CASES]
    fn = functools.partial(verify_lib.failure_cause, CFG)
    for code, t in (fn(v), jax.jit(fn)(v), jax.vmap(fn)(v)):
        np.testing.assert_array_equal(code, want_code)
        np.testing.assert_array_equal(t, want_t)
        np.testing.assert_array_equal(code == 0, v.success)
    v2 = jax.tree.map(lambda x: x.reshape((2, len(CASES) // 2) + x.shape[1:]), v)
    code, t = jax.jit(fn)(v2)
    assert code.shape == (2, len(CASES) // 2)
    np.testing.assert_array_equal(code.ravel(), want_code)


def test_robust_keeps_each_plants_cause():
    """``robust`` with the settings: [C, k] causes of every run, the verdicts unchanged."""
    v = _batch()
    k = 3
    c = len(CASES) // k
    v = jax.tree.map(lambda x: x[:c * k], v)
    with_causes = verify_lib.robust(v, k, quorum=2, require_first=True, config=CFG)
    plain = verify_lib.robust(v, k, quorum=2, require_first=True)
    assert plain.plant_cause is None and plain.plant_transition is None
    np.testing.assert_array_equal(with_causes.success, plain.success)
    np.testing.assert_array_equal(with_causes.plant_success, plain.plant_success)
    want = np.array([CAUSE[x] for _, _, x, _ in CASES[:c * k]]).reshape(c, k)
    np.testing.assert_array_equal(with_causes.plant_cause, want)
    np.testing.assert_array_equal(with_causes.plant_transition,
                                  np.array([w for _, _, _, w in CASES[:c * k]]).reshape(c, k))
    np.testing.assert_array_equal(with_causes.plant_success * k, (want == 0).sum(-1))


def test_failure_cause_needs_the_transitions():
    v = verify_lib.Verification(success=jnp.ones(()), landed=None, on_goal=None,
                                contact_error=jnp.zeros(()), transitions=None)
    with pytest.raises(ValueError, match="settle records"):
        verify_lib.failure_cause(CFG, v)


def test_search_result_summarizes_the_rejections():
    r = tree.SearchResult(False, None, None, 10, 2, 2, 0.0, float("nan"), 2)
    assert (r.rejection_causes, r.rejection_transitions, r.rejected_plants_passed) == ({}, {}, {})
    ok, fall, err, settle = CAUSE["ok"], CAUSE["fall"], CAUSE["contact_error"], CAUSE["settle"]
    r.rejected_plant_causes = np.array([[fall, ok, ok, err], [ok, settle, err, err]])
    r.rejected_plant_transitions = np.array([[0, -1, -1, 2], [-1, -1, 2, 3]])
    assert r.rejection_causes == {"ok": 3, "fall": 1, "contact_error": 3, "settle": 1}
    assert r.rejection_transitions == {-1: 1, 0: 1, 2: 2, 3: 1}
    assert r.rejected_plants_passed == {1: 1, 2: 1}
