"""The README's API example runs as written."""

import re
from pathlib import Path


def test_readme_api_example_runs():
    src = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    m = re.search(r"## API in a few lines\n\n```python\n(.*?)```", src, re.S)
    assert m, "README lost its API example"
    ns: dict = {}
    exec(compile(m.group(1), "README.md", "exec"), ns)
    assert ns["ll"].shape == (10, 2)
    assert ns["learner"].memory.n_concepts == 6
