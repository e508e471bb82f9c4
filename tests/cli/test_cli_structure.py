"""The command table of ``rigctl``: lazy imports, a broken module that breaks
only its own command, ``python -m rigctl``, help text on every argument, and
``info`` on an MCAP file with several topics."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

import rigctl.cli
from rigctl.cli import COMMANDS, Command, _parsers, build_parser, main

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "config" / "examples" / "iso8608-c-85kmh.mcap"
COMMAND_MODULES = sorted({f"rigctl.cli.{c.module}" for c in COMMANDS})


def _modules_after(argv: list[str]) -> set[str]:
    """The modules loaded by ``rigctl ARGV`` (which exits), in a fresh interpreter."""
    code = (
        "import sys\n"
        "from rigctl.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        "sys.stderr.write('\\n' + ' '.join(sorted(sys.modules)))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
        timeout=120,
    )
    return set(proc.stderr.rsplit("\n", 1)[-1].split())


def test_help_imports_no_command_module_nor_numpy_or_scipy():
    loaded = _modules_after(["--help"])
    assert "rigctl.cli" in loaded  # the probe works
    assert not loaded & set(COMMAND_MODULES)
    assert not {m for m in loaded if m.split(".")[0] in ("scipy", "numpy", "pydantic")}


def test_command_help_imports_only_that_command():
    loaded = _modules_after(["model", "transfer", "--help"])
    assert "rigctl.cli.model" in loaded
    assert not loaded & (set(COMMAND_MODULES) - {"rigctl.cli.model"})
    # the transfer functions need numpy only: the fit and the simulation stay out
    assert not {m for m in loaded if m.startswith(("scipy.optimize", "scipy.signal"))}


def test_the_table_matches_what_the_modules_register():
    parser = build_parser(full=True)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == {c.name for c in COMMANDS}
    helps = {a.dest: a.help for a in sub._choices_actions}
    for c in COMMANDS:
        assert helps[c.name] == c.help, c.name
        # a command runs a function, or is a group of subcommands that each do
        leaves = [
            q
            for q in _parsers(sub.choices[c.name])
            if not any(isinstance(a, argparse._SubParsersAction) for a in q._actions)
        ]
        assert leaves and all(q.get_default("func") is not None for q in leaves), c.name


def test_every_argument_of_every_command_has_help():
    missing = []
    n = 0
    for p in _parsers(build_parser(full=True)):
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for choice in a._choices_actions:
                    n += 1
                    if not choice.help:
                        missing.append(f"{p.prog} {choice.dest}")
                continue
            n += 1
            if not a.help or a.help == argparse.SUPPRESS:
                missing.append(f"{p.prog} {'/'.join(a.option_strings) or a.dest}")
    assert n > 100
    assert not missing, "arguments without help: " + ", ".join(missing)


@pytest.fixture
def broken_command(monkeypatch):
    """A table with a command whose module raises on import."""
    name = "rigctl.cli._broken_for_test"

    real = rigctl.cli.importlib.import_module

    def fake_import(mod, *a, **k):
        if mod == name:
            raise ImportError("No module named 'nonexistent_dependency'")
        return real(mod, *a, **k)

    monkeypatch.setattr(rigctl.cli.importlib, "import_module", fake_import)
    monkeypatch.setattr(
        rigctl.cli,
        "COMMANDS",
        (*COMMANDS, Command("broken", "_broken_for_test", "a command whose module fails")),
    )
    return name


def test_a_broken_module_breaks_only_its_own_command(broken_command, capsys):
    assert main(["broken", "x"]) == 1
    err = capsys.readouterr().err
    assert broken_command in err and "ImportError" in err and "nonexistent_dependency" in err
    # its own help fails the same way, clearly
    assert main(["broken", "--help"]) == 1
    assert broken_command in capsys.readouterr().err
    # the others still run, and the overview still lists every command
    assert main(["info", str(EXAMPLE), "--topic", "/drive", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["topic"] == "/drive"
    with pytest.raises(SystemExit) as ex:
        main(["--help"])
    assert ex.value.code == 0
    out = capsys.readouterr().out
    assert "broken" in out and "a command whose module fails" in out and "iterate" in out


def test_a_module_raising_at_import_is_reported(monkeypatch, capsys):
    # not only ImportError: a module whose top level raises anything
    real = rigctl.cli.importlib.import_module

    def fake_import(mod, *a, **k):
        if mod == "rigctl.cli._raises":
            raise RuntimeError("config table is inconsistent")
        return real(mod, *a, **k)

    monkeypatch.setattr(rigctl.cli.importlib, "import_module", fake_import)
    monkeypatch.setattr(rigctl.cli, "COMMANDS", (*COMMANDS, Command("raises", "_raises", "h")))
    assert main(["raises"]) == 1
    assert (
        "rigctl.cli._raises failed to import: RuntimeError: config table is inconsistent"
        in capsys.readouterr().err
    )


def test_python_dash_m_rigctl():
    from rigctl import __version__

    proc = subprocess.run(
        [sys.executable, "-m", "rigctl", "--version"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0 and proc.stdout.strip() == f"rigctl {__version__}"
    proc = subprocess.run(
        [sys.executable, "-m", "rigctl", "nonsense"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2 and "invalid choice: 'nonsense'" in proc.stderr


def test_unknown_and_missing_commands_exit_2(capsys):
    for argv in ([], ["nonsense"], ["--log-level", "loud", "info", "x"]):
        with pytest.raises(SystemExit) as ex:
            main(argv)
        assert ex.value.code == 2, argv


def test_info_lists_every_topic_and_its_channels(capsys):
    # The example holds /target and /drive (time histories) and /metadata.
    assert main(["info", str(EXAMPLE)]) == 0
    out = capsys.readouterr().out
    for text in (
        "topic /target: time history",
        "topic /drive: time history",
        "topic /metadata: records",
        "middle_lvdt",
        "rear_lvdt",
        "middle_drive",
        "rear_drive",
    ):
        assert text in out, text
    assert main(["info", str(EXAMPLE), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    by_topic = {t["topic"]: t for t in info["topics"]}
    assert list(by_topic) == ["/target", "/drive", "/metadata"]
    assert [c["name"] for c in by_topic["/target"]["channels"]] == ["middle_lvdt", "rear_lvdt"]
    assert [c["name"] for c in by_topic["/drive"]["channels"]] == ["middle_drive", "rear_drive"]
    assert by_topic["/drive"]["sample_rate"] == 1000.0
    assert by_topic["/metadata"]["kind"] == "records"
    assert "channels" not in info  # two time histories: none is "the" one


def test_info_and_convert_name_the_cli_option(tmp_path, capsys):
    assert main(["info", str(EXAMPLE), "--topic", "/nope"]) == 2
    err = capsys.readouterr().err
    assert "no topic '/nope'" in err and "/target, /drive, /metadata" in err
    assert main(["convert", str(EXAMPLE), str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "choose one with --topic" in err and "topic=" not in err
    assert not (tmp_path / "x.csv").exists()
    assert main(["convert", str(EXAMPLE), str(tmp_path / "x.csv"), "--topic", "/drive"]) == 0


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("rigctl it", "iterate"),
        ("rigctl model tr", "transfer"),
        ("rigctl info --to", "--topic"),
    ],
)
def test_shell_completion_with_argcomplete(tmp_path, line, expected):
    pytest.importorskip("argcomplete")
    import os

    out = tmp_path / "completions"
    env = {
        **os.environ,
        "_ARGCOMPLETE": "1",
        "COMP_LINE": line,
        "COMP_POINT": str(len(line)),
        "_ARGCOMPLETE_STDOUT_FILENAME": str(out),
        "_ARGCOMPLETE_IFS": "\n",
    }
    proc = subprocess.run(
        [sys.executable, "-m", "rigctl"],
        env=env,
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert out.read_text().split() == [expected]
