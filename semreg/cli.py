"""The ``semreg`` command line: a thin typer shell over library functions.

Each area contributes a sub-app from its own ``cli`` module; errors from the library
(:class:`SemregError`) become a one-line message and exit code 2 here, never in library code.
"""

from __future__ import annotations

import importlib
import sys

import typer

from semreg.errors import SemregError

app = typer.Typer(
    name="semreg",
    help="Indoor semantic region mapping: simulator, datasets, classifier, online mapping.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)

# Explicit registry of sub-apps: (module, attribute, command name).
_SUBAPPS: list[tuple[str, str, str]] = [
    ("semreg.sim.cli", "app", "sim"),
    ("semreg.data.cli", "app", "dataset"),
    ("semreg.classify.cli", "app", "classify"),
    ("semreg.mapper.cli", "app", "mapper"),
    ("evaluation.cli", "app", "eval"),
]
# Explicit registry of top-level commands: (module, function, command name).
_COMMANDS: list[tuple[str, str, str]] = [
    ("semreg.online.cli", "map_command", "map"),
    ("semreg.online.cli", "demo_command", "demo"),
]


def _register() -> None:
    for module, attr, name in _SUBAPPS:
        app.add_typer(getattr(importlib.import_module(module), attr), name=name)
    for module, attr, name in _COMMANDS:
        app.command(name=name)(getattr(importlib.import_module(module), attr))


_register()


def main() -> None:
    """Entry point: run the app, turning library errors into a message and exit code 2."""
    try:
        app(standalone_mode=False)
    except SemregError as exc:
        typer.secho(f"error: {exc}", err=True, fg=typer.colors.RED)
        sys.exit(2)
    except typer.Abort:
        sys.exit(1)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.TyperException as exc:
        # Usage errors (typer's bundled click): one line naming the flag and the value, not
        # the usage box or a traceback.
        fmt = getattr(exc, "format_message", None)
        if fmt is None:
            raise
        typer.secho(f"error: {' '.join(str(fmt()).split())}", err=True, fg=typer.colors.RED)
        sys.exit(int(getattr(exc, "exit_code", 2)))


if __name__ == "__main__":
    main()
