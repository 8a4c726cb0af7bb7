"""The trainers' settings load without torch or numpy, and each field says what it sets."""

import dataclasses
import subprocess
import sys

import pytest

from irpo_train.base.settings import help_of, setting
from irpo_train.task.bc_config import BCConfig
from irpo_train.task.cycle_config import CycleConfig
from irpo_train.task.ppo_config import KLPPOConfig


def test_the_configs_import_neither_torch_nor_numpy():
    code = ("import sys\n"
            "import irpo_train.task.bc_config, irpo_train.task.cycle_config, "
            "irpo_train.task.ppo_config\n"
            "print(sorted(m for m in ('torch', 'numpy', 'stable_baselines3', 'gymnasium', "
            "'irpo_train.task.task') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("config", [KLPPOConfig, BCConfig, CycleConfig])
def test_every_field_has_its_help(config):
    helps = help_of(config)
    assert set(helps) == {f.name for f in dataclasses.fields(config)}
    assert all(text and text == text.strip() for text in helps.values()), config


def test_a_setting_is_a_field_with_its_default_and_help():
    @dataclasses.dataclass
    class Example:
        steps: int = setting(3, """
            Steps
            to take.""")
        sizes: list[int] = setting(factory=lambda: [1, 2], help="Sizes.")
        plain: str = "x"

    assert dataclasses.fields(Example)[0].default == 3
    assert Example().sizes == [1, 2] and Example().sizes is not Example().sizes
    assert help_of(Example) == {"steps": "Steps\nto take.", "sizes": "Sizes.", "plain": ""}
