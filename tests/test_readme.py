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


def test_uncertainty_guide_examples_run():
    """docs/uncertainty.md's examples, the same way."""
    guide = README.parent / "docs" / "uncertainty.md"
    blocks = re.findall(r"```python\n(.*?)```", guide.read_text(), flags=re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    try:
        for index, code in enumerate(blocks):
            exec(compile(code, f"docs/uncertainty.md block {index}", "exec"), namespace)
    finally:
        env = namespace.get("env")
        if env is not None:
            env.close()
