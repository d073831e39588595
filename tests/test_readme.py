"""The README's Python examples run as written, in order, in one namespace (as a reader would
paste them); the PPO example with a tiny budget."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 3
    namespace: dict = {}
    try:
        for index, code in enumerate(blocks):
            # The training example would run for minutes: same code, 256 steps.
            code = re.sub(r"\.learn\(\s*[\d_]+\s*\)", ".learn(256)", code)
            code = code.replace('PPO("MlpPolicy", vec,', 'PPO("MlpPolicy", vec, n_steps=64,')
            exec(compile(code, f"README block {index}", "exec"), namespace)
    finally:
        for name in ("vec", "env"):
            obj = namespace.get(name)
            if obj is not None and hasattr(obj, "close"):
                obj.close()
