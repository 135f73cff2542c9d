"""Stepping-stone terrains: generator properties, JSON files, the MJX stone world, where contact
points lie (verification of plans on terrains: test_verify.py)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxplan import robot as robot_lib
from mjxplan import terrain as terrain_lib

CFG = terrain_lib.TerrainConfig()


# ------------------------------------------------------------------------------------------
# Generator.


@pytest.mark.parametrize("ratio", [0.7, 0.5])
def test_generator_properties_over_200_seeds(ratio):
    keys = jax.vmap(jax.random.key)(jnp.arange(200))
    gen = jax.jit(jax.vmap(lambda k: terrain_lib.make(k, ratio)))
    t, t_again = gen(keys), gen(keys)
    for a, b in zip(jax.tree.leaves(t), jax.tree.leaves(t_again)):
        np.testing.assert_array_equal(a, b)                              # deterministic
    one = terrain_lib.from_seed(17, ratio)
    np.testing.assert_array_equal(one.centers, t.centers[17])           # same as the batch
    present = np.asarray(t.present)
    assert (present.sum(-1) == CFG.num_stones - CFG.removed).all()      # 9 removed
    fixed = np.array(CFG.start + CFG.goal)
    assert present[:, fixed].all()                                      # never start/goal
    side = ratio * CFG.base_side
    np.testing.assert_allclose(t.sides, side, rtol=1e-6)
    idx = np.arange(CFG.num_stones)
    grid = np.stack([(idx % 7 - 3) * 0.18, (idx // 7 - 2) * 0.14], -1)
    dev = np.abs(np.asarray(t.centers)[..., :2] - grid)
    bound = 0.375 * (np.array(CFG.spacing) - side)
    assert (dev <= bound + 1e-6).all()
    assert (dev.max(axis=(0, 1)) > 0.9 * bound).all()                  # the jitter is used
    z = np.asarray(t.centers)[..., 2]
    assert (np.abs(z) <= 0.02 + 1e-7).all() and np.abs(z).max() > 0.019
    assert len({tuple(np.where(~p)[0]) for p in present}) > 190         # seeds differ


def test_bad_seed_and_ratio_give_one_line_errors():
    for bad in ("3", 2.5, None, True):
        with pytest.raises(terrain_lib.TerrainError, match="seed must be an integer"):
            terrain_lib.from_seed(bad)
    for bad in (0.0, 1.5, -1, "big"):
        with pytest.raises(terrain_lib.TerrainError) as e:
            terrain_lib.from_seed(0, bad)
        assert "\n" not in str(e.value) and "ratio" in str(e.value)


# ------------------------------------------------------------------------------------------
# JSON files.


def test_json_round_trip_is_exact(tmp_path):
    for seed, ratio in [(0, 0.7), (5, 0.55), (99, 0.5)]:
        t = terrain_lib.from_seed(seed, ratio)
        path = tmp_path / f"t{seed}.json"
        terrain_lib.save(t, path)
        back = terrain_lib.load(path)
        for a, b in zip(jax.tree.leaves(t), jax.tree.leaves(back)):
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(a, b)
        terrain_lib.save(back, tmp_path / "again.json")
        assert (tmp_path / "again.json").read_text() == path.read_text()


def _doc():
    return terrain_lib.to_json(terrain_lib.from_seed(3, 0.6))


def _bad_docs():
    d = _doc()
    yield "not an object", [1, 2]
    yield "wrong schema", {**d, "schema": "other/9"}
    yield "unknown field", {**d, "colour": "red"}
    yield "no stones", {**d, "stones": []}
    yield "short stone", {**d, "stones": [[0.0, 0.0, 0.0]] + d["stones"][1:]}
    yield "NaN", {**d, "stones": [[float("nan"), 0, 0, 0.1]] + d["stones"][1:]}
    yield "negative side", {**d, "stones": [[0, 0, 0, -0.1]] + d["stones"][1:]}
    yield "present length", {**d, "present": d["present"][:-1]}
    yield "start length", {**d, "start": d["start"][:3]}
    yield "goal out of range", {**d, "goal": [0, 1, 2, 99]}
    yield "shared start stone", {**d, "start": [23, 23, 21, 7]}
    absent = d["present"].index(False)
    yield "goal stone absent", {**d, "goal": [absent] + d["goal"][1:]}
    yield "ground above a top", {**d, "ground": 1.0}


@pytest.mark.parametrize("name,doc", list(_bad_docs()), ids=[n for n, _ in _bad_docs()])
def test_malformed_files_fail_with_one_line_error(tmp_path, name, doc):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(terrain_lib.TerrainError) as e:
        terrain_lib.load(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(terrain_lib.TerrainError, match="cannot read"):
        terrain_lib.load(tmp_path / "missing.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(terrain_lib.TerrainError, match="not valid JSON"):
        terrain_lib.load(tmp_path / "x.json")


def test_user_layout_with_defaults():
    doc = {"schema": terrain_lib.SCHEMA,
           "stones": [[x, y, 0.0, 0.1] for x in (0.0, 0.2) for y in (0.14, -0.14, 0.4)] +
                     [[0.4, 0.0, 0.05, 0.2]],
           "start": [0, 1, 3, 4], "goal": [2, 5, 6, 3]}
    t = terrain_lib.from_json(doc)
    assert t.num_stones == 7 and bool(t.present.all())
    np.testing.assert_allclose(float(t.ground), -0.2)


# ------------------------------------------------------------------------------------------
# The stone world and verification.


@pytest.fixture(scope="module")
def stones_robot():
    return robot_lib.load(num_stones=CFG.num_stones)


def test_world_model_places_stones(stones_robot):
    t = terrain_lib.from_seed(4, 0.65)
    m = terrain_lib.world_model(stones_robot, t)
    ids = stones_robot.ids.stone_geoms
    pos, size = np.asarray(m.geom_pos)[ids], np.asarray(m.geom_size)[ids]
    c, present = np.asarray(t.centers), np.asarray(t.present)
    np.testing.assert_allclose(pos[present, :2], c[present, :2], atol=1e-7)
    np.testing.assert_allclose((pos + size)[present, 2], c[present, 2], atol=1e-6)   # tops
    np.testing.assert_allclose((pos - size)[present, 2], -0.2, atol=1e-6)            # ground
    np.testing.assert_allclose(size[present, 0], 0.5 * 0.65 * 0.14, rtol=1e-6)
    assert (pos[~present, 2] < -50).all()
    with pytest.raises(ValueError, match="num_stones=3"):
        terrain_lib.world_model(stones_robot, t.replace(centers=t.centers[:3],
                                                        sides=t.sides[:3],
                                                        present=t.present[:3]))


def test_straight_plan():
    found = [s for s in range(120) if terrain_lib.straight_plan(terrain_lib.from_seed(s)) is not None]
    assert 0 < len(found) < 40
    plan = terrain_lib.straight_plan(terrain_lib.from_seed(found[0]))
    np.testing.assert_array_equal(plan[0], np.array(CFG.start) + 1)
    np.testing.assert_array_equal(plan[-1], CFG.goal)
