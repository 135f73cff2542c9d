"""Hand-made terrains shared by the search tests (imported by them: pytest puts ``tests/`` on
the path)."""

from mjxplan import terrain as terrain_lib

START, GOAL = [6, 2, 4, 0], [7, 3, 5, 1]


def one_step_terrain(far: float = 0.0) -> dict:
    """Two rows of 4 stones (index = row * 4 + col; row 0 right, row 1 left): the goal is the
    start moved one column ahead; ``far`` moves the last column away."""
    stones = [[(c - 1.5) * 0.18, (r - 0.5) * 0.30, 0.0, 0.1] for r in range(2) for c in range(4)]
    for s in stones:
        if s[0] > 0.2:
            s[0] += far
    return {"schema": terrain_lib.SCHEMA, "stones": stones, "start": START, "goal": GOAL}
