"""Build hook: the bundled weights live in the repository's top-level ``weights/``; ``build_py`` copies them into
the package (``dlnet_cli/bundled_weights/``) so a regular (non-editable) install carries them. Everything else is
in pyproject.toml."""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

WEIGHTS = ("dlnet-ll-416x128.safetensors", "README.md")


class BuildPyWithWeights(build_py):
    def run(self) -> None:
        super().run()
        src = Path(__file__).resolve().parent / "weights"
        dest = Path(self.build_lib) / "dlnet_cli" / "bundled_weights"
        dest.mkdir(parents=True, exist_ok=True)
        for name in WEIGHTS:
            self.copy_file(str(src / name), str(dest / name))


setup(cmdclass={"build_py": BuildPyWithWeights})
