"""Everything is in pyproject.toml but this: the wheel's site-packages root gets
qdcli-gymnasium.pth (qdcli/gym_hook.py says why), which setuptools' configuration cannot
place there. build_py copies it next to the packages in build_lib, the wheel's purelib root;
for an editable install (`pip install -e .`, `make setup`), whose wheel holds no build_lib,
into the wheel's root directly (setuptools' editable_wheel points `install_lib` there)."""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

PTH = "qdcli-gymnasium.pth"


class BuildPyWithPth(build_py):
    def run(self) -> None:
        super().run()
        self.copy_file(str(Path(__file__).parent / PTH), str(Path(self.build_lib) / PTH))
        if self.editable_mode:
            wheel_root = self.get_finalized_command("install").install_lib
            self.copy_file(str(Path(__file__).parent / PTH), str(Path(wheel_root) / PTH))

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        return [*super().get_outputs(include_bytecode), str(Path(self.build_lib) / PTH)]


setup(cmdclass={"build_py": BuildPyWithPth})
