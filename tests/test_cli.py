"""The ``quadsim`` command: user mistakes get one line on stderr and exit code 2, nothing written."""

from __future__ import annotations

import pytest

from quadsim.cli import main



@pytest.mark.parametrize("argv", [
    ["fly", "--target", "1", "1", "1", "0"],                    # the path has its own targets
    ["fly", "--duration", "-3"],
    ["fly", "--duration", "nan"],
    ["fly", "--plant", "gazebo"],
    ["fly", "--horizon", "0"],
    ["fly", "--ts", "0.123"],                                   # not a multiple of the 5 ms step
    ["fly", "--payload", "-1"],
    ["fly", "--mass-scale", "0"],
    ["fly", "--inertia-scale", "-1"],
    ["fly", "--model", "no/such/scene.xml"],
    ["fly", "--controller", "offset-free", "--poles", "0.1", "0.2", "1.5"],
    ["check", "--model", "no/such/scene.xml"],
    ["figures", "no-such-figure"],
    ["bench", "no-such-benchmark"],
    ["render", "no/such/log.mcap"],
    ["replay", "no/such/log.mcap"],
])
def test_user_mistakes_give_one_line_and_exit_2(argv, capsys, tmp_path):
    log = tmp_path / "run.mcap"
    if argv[0] == "fly":
        argv = [*argv, "--no-video", "--log", str(log)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("quadsim: error:") and len(err.splitlines()) == 1, err
    assert not log.exists()


def test_a_file_that_is_not_a_log_is_refused(tmp_path, capsys):
    bogus = tmp_path / "notes.mcap"
    bogus.write_text("not an MCAP file\n")
    for command in ("replay", "render", "compare"):
        assert main([command, str(bogus)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("quadsim: error:") and len(err.splitlines()) == 1, err
