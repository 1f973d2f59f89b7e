"""What a user reads: HTML pages escape what they show (jinja2 autoescaping), terminal summaries fit the terminal.

One short verified campaign whose scenario name is markup gives the report page and the verify summary; the
summaries are rendered at 80 and 120 columns and no line may be longer; colour appears on a TTY only.
"""

from __future__ import annotations

import os
import re

import pytest

import smcilc
from smcilc.cosim.cli import main
from smcilc.cosim.summary import format_table, paint, terminal_width, use_colour, verify_summary

MARKUP = '<img src=x onerror="alert(1)">&<b>'
ANSI = re.compile(r"\033\[[0-9;]*m")


@pytest.fixture(scope="module")
def verified(tmp_path_factory):
    out = tmp_path_factory.mktemp("output") / "verification"
    scenario = smcilc.load_scenario("gantry_disturbed_smc", {"trials": 4, "name": f"gantry {MARKUP}"})
    certificate = smcilc.verify(scenario, out=out)
    return scenario, certificate, out


def _growth(certificate) -> str:
    from smcilc.optim.growth import describe_growth

    return describe_growth(certificate.answers["transient_growth"], certificate.law["map_symbol"])


def test_the_report_escapes_the_scenario_name(verified):
    scenario, _, out = verified
    page = (out / "report.html").read_text(encoding="utf-8")
    assert MARKUP not in page and "<img src=x" not in page and 'onerror="' not in page
    assert "gantry &lt;img src=x onerror=&#34;alert(1)&#34;&gt;&amp;&lt;b&gt;" in page
    assert page.count("<img ") == page.count('src="data:image/png;base64,')  # only the figures are images


@pytest.mark.parametrize("width", [80, 120])
def test_the_verify_summary_fits_the_width(verified, width):
    scenario, certificate, out = verified
    text = verify_summary(certificate, scenario.name, out, _growth(certificate), width)
    assert max(len(line) for line in text.splitlines()) <= width, text
    wide = verify_summary(certificate, scenario.name, out, _growth(certificate))
    assert max(len(line) for line in wide.splitlines()) > 120  # the cells are long enough to need wrapping
    assert text.splitlines()[0].startswith(f"{scenario.name} (smc)") and ": FAIL (" in " ".join(text.split())
    assert "; required optimal, converges, learns, well_posed, cosim_consistent: FAIL (" in " ".join(text.split())
    for check in certificate.checks:  # rows wrap within their column: the name's first words are on its first line
        assert " ".join(check.name.split()[:3]) in text
    statuses = re.findall(r"  (pass|fail|not_applicable)( \(undecided\))?$", text, re.M)
    assert len(statuses) == len(certificate.checks)
    assert "\033[" not in text


def test_smcilc_verify_prints_within_columns(verified, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "80")
    path = tmp_path / "s.toml"
    path.write_text('trials = 3\nhorizon = 11\n[plant]\nbundled = "gantry_x"\n[reference]\nkind = "paper_gantry"\n'
                    '[law]\nkind = "smc"\nalpha = 0.5\n')
    assert main(["verify", str(path), "--out", str(tmp_path / "v"), "--quiet"]) == 1  # 3 trials do not learn
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("s (smc): gamma = ") and max(map(len, lines)) <= 80


def test_colour_only_on_a_tty(verified, monkeypatch, tmp_path):
    scenario, certificate, out = verified
    coloured = verify_summary(certificate, scenario.name, out, _growth(certificate), 80, colour=True)
    assert "\033[31mFAIL\033[0m" in coloured and "\033[32m" in coloured
    assert max(len(ANSI.sub("", line)) for line in coloured.splitlines()) <= 80  # codes take no columns
    assert ANSI.sub("", coloured) == verify_summary(certificate, scenario.name, out, _growth(certificate), 80)
    monkeypatch.delenv("NO_COLOR", raising=False)
    monkeypatch.setenv("TERM", "xterm")
    leader, follower = os.openpty()
    with open(follower, "w") as tty, open(tmp_path / "file.txt", "w") as file:
        assert use_colour(tty) and not use_colour(file)
        monkeypatch.setenv("NO_COLOR", "1")
        assert not use_colour(tty)
        monkeypatch.delenv("NO_COLOR")
        monkeypatch.setenv("TERM", "dumb")
        assert not use_colour(tty)
    os.close(leader)
    assert paint("x", "red", False) == "x"


def test_format_table_wraps_at_words_and_refuses_ragged_rows():
    rows = [["a", "one two three four five six seven eight nine ten"], ["bb", "x"]]
    text = format_table(["k", "value"], rows, width=24)
    assert text.splitlines() == ["k   value", "--  --------------------", "a   one two three four",
                                 "    five six seven eight", "    nine ten", "bb  x"]
    assert format_table(["k", "value"], rows).splitlines()[2] == "a   " + rows[0][1]  # no width: one line each
    long = format_table(["name"], [["x" * 50]], width=20)
    assert max(map(len, long.splitlines())) <= 20 and "".join(long.splitlines()[2:]) == "x" * 50
    with pytest.raises(ValueError, match="every row needs 2 cells"):
        format_table(["k", "value"], [["only one"]])


def test_the_width_is_the_terminals_and_a_pipe_is_not_wrapped(monkeypatch, tmp_path):
    import fcntl
    import struct
    import termios

    monkeypatch.delenv("COLUMNS", raising=False)
    leader, follower = os.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    with open(follower, "w") as tty, open(tmp_path / "file.txt", "w") as file:
        assert terminal_width(tty) == 120 and terminal_width(file) is None
        monkeypatch.setenv("COLUMNS", "80")
        assert terminal_width(tty) == terminal_width(file) == 80
    os.close(leader)
