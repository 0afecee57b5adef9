"""`vlascope gallery`: one picture of every shift type at every level."""

from __future__ import annotations

import matplotlib.image
import numpy as np
import pytest

from vlascope_gym.cli import COMMANDS, build_parser
from vlascope_gym.perturb import SHIFT_TYPES, gallery
from vlascope_gym.perturb.levels import LEVELS


@pytest.fixture(scope="module")
def cells():
    return gallery.frames(task=0, size=32, seed=0, init_state=0, progress=False)


def test_gallery_cells_differ_by_shift(cells):
    assert set(cells) == {("id", 0)} | {(t, lv) for t in SHIFT_TYPES for lv in LEVELS}
    reference, instruction = cells[("id", 0)]
    assert reference.shape == (32, 32, 3)
    for shift in ("background", "camera", "light", "noise"):
        for level in LEVELS:
            assert not np.array_equal(cells[(shift, level)][0], reference), (shift, level)
    for level in LEVELS:
        assert cells[("language", level)][1] != instruction
        assert np.array_equal(cells[("language", level)][0], reference)


def test_the_command_writes_one_picture(cells, tmp_path, capsys, monkeypatch):
    # The cells come from the fixture (the scene runs once per module); the command's own
    # validation, layout and output are what this checks.
    monkeypatch.setattr(gallery, "frames", lambda *a, **k: cells)
    out = tmp_path / "gallery.png"
    args = build_parser().parse_args(["gallery", "--out", str(out), "--size", "32", "--levels"])
    assert args._run(args) == 0
    image = matplotlib.image.imread(out)
    assert image.shape[0] > image.shape[1] > 400  # 7 rows, 6 columns
    assert "| camera | 3 |" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--task", "12"], "task"),
        (["--init-state", "50"], "init-state"),
        (["--out", "g.jpg"], ".png"),
    ],
)
def test_gallery_refuses_bad_arguments(argv, message):
    assert COMMANDS["gallery"][0] == "vlascope_gym.perturb.gallery"
    args = build_parser().parse_args(["gallery", *argv])
    with pytest.raises(SystemExit, match=message):
        args._run(args)
