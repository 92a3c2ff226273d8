"""The README's "Using HGG in your own pipeline" example runs as written."""

import contextlib
import io
import re
from pathlib import Path

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def section_code(heading: str) -> str:
    section = README.split(f"## {heading}", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, f"expected one python block under {heading!r}"
    return blocks[0]


def test_pipeline_example_runs_and_prints_what_it_says():
    code = section_code("Using HGG in your own pipeline")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(code, "README.md", "exec"), {})
    expected = code.strip().splitlines()[-1].split("# ", 1)[1]
    assert printed.getvalue().strip().splitlines()[-1] == expected
