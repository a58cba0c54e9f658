"""Running `ugna ...` in the test process."""
from ugna.cli import main


def cli(argv: list, capsys) -> tuple[int, str]:
    """(exit code, stderr) of `ugna ARGV` run in this process."""
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:  # argparse
        rc = e.code
    return rc, capsys.readouterr().err
