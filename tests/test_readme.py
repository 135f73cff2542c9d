"""Every ```python block of README.md runs, so the examples cannot drift from the code.

Each block is executed on its own (``exec`` in a fresh namespace, in a temporary working
directory), one test per block, with ids ``L<line>`` (the block's first line in README.md).

Slow blocks: a block whose first line is the comment ``# test: slow`` is marked
``@pytest.mark.slow`` (run with ``-m slow``). None is today: each library example jits one
MJX rollout or verification, about 50 s on the 2-core CPU, under the ~90 s allowed in the
default suite.

Claims: ``EXPECTED_OUTPUT`` holds, per block (found by a call only it makes), a regular
expression its printed output must match, so an example that runs but no longer shows what
its comment says (a plan that falls) fails.
"""

import contextlib
import io
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
SLOW_MARK = "# test: slow"

#: A call only that block makes -> what its output must match.
EXPECTED_OUTPUT = {
    # The 64 random flat-ground plans: transition success (most succeed), contact error (m).
    "rollout.rollout(go2": r"^(1\.0|0\.9\d*) 0\.0\d+$",
    # The straight plan on environment 6 reaches the goal: success, contact error (m).
    "verify.verify(": r"^\[ ?True\] \[0\.00\d+\]$",
}


def python_blocks(text: str) -> list[tuple[int, str]]:
    """(first code line number, code) of every ```python fenced block of ``text``."""
    blocks, lines = [], text.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].strip() == "```python":
            j = i + 1
            while j < len(lines) and lines[j].strip() != "```":
                j += 1
            blocks.append((i + 2, "\n".join(lines[i + 1:j]) + "\n"))
            i = j
        i += 1
    return blocks


BLOCKS = python_blocks(README.read_text())


def is_slow(code: str) -> bool:
    return code.lstrip().startswith(SLOW_MARK)


def _params():
    for line, code in BLOCKS:
        yield pytest.param(line, code, id=f"L{line}",
                           marks=[pytest.mark.slow] if is_slow(code) else [])


def test_the_readme_has_examples_and_every_claim_its_block():
    assert len(BLOCKS) >= 2
    for call in EXPECTED_OUTPUT:
        assert sum(call in code for _, code in BLOCKS) == 1, call


@pytest.mark.parametrize("line,code", list(_params()))
def test_readme_block_runs(line, code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, f"{README}:{line}", "exec"), {"__name__": "__readme__"})
    printed = out.getvalue().strip()
    for call, pattern in EXPECTED_OUTPUT.items():
        if call in code:
            assert re.search(pattern, printed, re.M), (
                f"README.md:{line}: printed {printed!r}, expected {pattern!r}")


def test_blocks_are_found_and_slow_marks_read():
    text = "x\n```python\n# test: slow\nprint(1)\n```\n```bash\nls\n```\n```python\nprint(2)\n```\n"
    blocks = python_blocks(text)
    assert blocks == [(3, "# test: slow\nprint(1)\n"), (10, "print(2)\n")]
    assert [is_slow(code) for _, code in blocks] == [True, False]
