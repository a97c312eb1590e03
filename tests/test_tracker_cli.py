"""The tracker-server command line: sub-commands load independently."""

import pytest

from tracker_server import cli


def test_only_the_chosen_command_is_imported(monkeypatch):
    monkeypatch.setitem(cli.COMMANDS, "broken", ("tracker_server.no_such_module", "a broken command"))
    # A broken command does not stop the others from parsing...
    args = cli.build_parser(["to-fap", "in.stream", "out.fap"]).parse_args(["to-fap", "in.stream", "out.fap"])
    assert args.command == "to-fap"
    # ...and choosing it fails on its own import.
    with pytest.raises(ModuleNotFoundError):
        cli.build_parser(["broken"])


def test_chosen_command_skips_global_options():
    assert cli._chosen_command(["--log-level", "DEBUG", "serve", "--source", "x"]) == "serve"
    assert cli._chosen_command(["--help"]) is None


@pytest.mark.parametrize(
    "argv",
    [
        ["--log-level", "WARNING", "to-fap", "a.stream", "b.fap"],
        ["to-fap", "a.stream", "b.fap", "--log-level", "WARNING"],
    ],
)
def test_log_level_before_or_after_the_command(argv):
    assert cli.build_parser(argv).parse_args(argv).log_level == "WARNING"


def test_log_level_defaults_to_info_and_refuses_nonsense(capsys):
    argv = ["to-fap", "a.stream", "b.fap"]
    assert cli.build_parser(argv).parse_args(argv).log_level == "INFO"
    with pytest.raises(SystemExit):
        cli.main(["to-fap", "a.stream", "b.fap", "--log-level", "LOUD"])
    assert "invalid choice: 'LOUD'" in capsys.readouterr().err


def test_every_option_has_help_and_says_what_it_takes():
    for name in cli.COMMANDS:
        parser = cli.build_parser([name])
        sub = next(a for a in parser._actions if a.dest == "command").choices[name]
        for action in sub._actions:
            if action.dest in ("help",):
                continue
            assert action.help, f"{name} {action.option_strings or action.dest} has no help"
            if action.option_strings and action.nargs != 0:
                assert action.metavar or action.choices, (
                    f"{name} {action.option_strings[0]} has no metavar saying what it takes"
                )
