"""The README's Python quick start prints what the README shows: the block
after `<!-- output-checked-python` runs as a script in a fresh directory,
and its output must equal the text block that follows it."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def blocks_after(lines, i):
    """The contents of the next two fenced blocks after line i."""
    out, cur, inside = [], [], False
    for line in lines[i + 1 :]:
        if line.startswith("```"):
            if inside:
                out.append("\n".join(cur) + "\n")
                cur = []
                if len(out) == 2:
                    return out
            inside = not inside
            continue
        if inside:
            cur.append(line)
    raise AssertionError("a checked block needs its code and its output")


def test_the_readmes_python_quick_start_prints_what_the_readme_shows(tmp_path):
    lines = (ROOT / "README.md").read_text().splitlines()
    marks = [i for i, l in enumerate(lines) if l.startswith("<!-- output-checked-python")]
    assert marks, "README.md has no checked Python block"
    for i in marks:
        code, shown = blocks_after(lines, i)
        done = subprocess.run(
            [sys.executable, "-c", code],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert done.returncode == 0, done.stderr
        assert done.stdout == shown
