"""The README's Python examples run as written, in order, in one namespace (as a reader would
paste them); the PPO example with a tiny budget."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def run_python_blocks(path: Path, minimum: int, shorten=lambda code: code) -> None:
    """Run the file's ```python blocks in order in one namespace; close ``vec`` / ``env``."""
    blocks = re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)
    assert len(blocks) >= minimum
    namespace: dict = {}
    try:
        for index, code in enumerate(blocks):
            exec(compile(shorten(code), f"{path.name} block {index}", "exec"), namespace)
    finally:
        for name in ("vec", "env"):
            obj = namespace.get(name)
            if obj is not None and hasattr(obj, "close"):
                obj.close()


def _short_training(code: str) -> str:
    """The training example would run for minutes: same code, 256 steps."""
    code = re.sub(r"\.learn\(\s*[\d_]+\s*\)", ".learn(256)", code)
    return code.replace('PPO("MlpPolicy", vec,', 'PPO("MlpPolicy", vec, n_steps=64,')


def test_readme_examples_run():
    run_python_blocks(README, 3, _short_training)


def test_uncertainty_guide_examples_run():
    """docs/uncertainty.md's examples, the same way."""
    run_python_blocks(README.parent / "docs" / "uncertainty.md", 2)


def test_multiagent_guide_examples_run():
    """docs/multiagent.md's examples, the same way."""
    run_python_blocks(README.parent / "docs" / "multiagent.md", 2)


def test_workflow_guide_example_runs(tmp_path, monkeypatch):
    """docs/workflow.md's Python examples (the workflow with 400 timesteps, in a temporary
    directory; SuperSuit + SB3 with 256)."""
    monkeypatch.chdir(tmp_path)
    run_python_blocks(
        README.parent / "docs" / "workflow.md",
        2,
        lambda code: _short_training(
            code.replace("timesteps=100_000", "timesteps=400").replace("episodes=10", "episodes=1")
        ),
    )
    assert (tmp_path / "runs" / "reach" / "model.zip").is_file()


def test_setup_commands_are_those_of_ci():
    """README's set-up block and .ci/run run the same commands, in the same order."""
    section = README.read_text().split("## Set up on a fresh machine", 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, flags=re.S).group(1)
    readme = [line for line in block.splitlines() if line.strip()]
    ci = (README.parent / ".ci" / "run").read_text().splitlines()
    assert [line for line in ci if line.startswith("python ")] == readme
