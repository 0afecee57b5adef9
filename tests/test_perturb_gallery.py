"""`vlascope gallery`: one picture of every shift type at every level."""

from __future__ import annotations

import matplotlib.image
import numpy as np
import pytest

from vlascope_gym.cli import COMMANDS, build_parser
from vlascope_gym.commands import gallery
from vlascope_gym.perturb import SHIFT_TYPES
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
        (["--task", "12"], "argument --task: task ids must be in 0-9"),
        (["--task", "99"], "argument --task: task ids must be in 0-9"),
        (["--init-state", "50"], "argument --init-state: --init-state must be an int in 0-49"),
        (["--size", "8"], "--size must be an int in 32-1024"),
        (["--out", "g.jpg"], "--out must name a .png file"),
    ],
)
def test_gallery_refuses_bad_arguments(argv, message, capsys):
    assert COMMANDS["gallery"][0] == "vlascope_gym.commands.gallery"
    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args(["gallery", *argv])
    err = capsys.readouterr().err.splitlines()
    assert exit_info.value.code == 2
    assert err[-1].startswith("vlascope gallery: error: ") and message in err[-1]
