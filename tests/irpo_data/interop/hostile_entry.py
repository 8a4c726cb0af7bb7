"""An entry point a hostile dataset names: calling it leaves a mark (a test fails if it does)."""

import os
from pathlib import Path


def make(**kwargs):
    Path(os.environ["IRPO_TEST_MARK"]).write_text("called")
    raise RuntimeError("the dataset's entry point ran")
