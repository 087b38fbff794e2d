"""The ``semreg`` command line: a thin typer shell over library functions.

Each area contributes a sub-app from its own ``cli`` module; errors from the library
(:class:`SemregError`) become a one-line message and exit code 2 here, never in library code.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any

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


def main(args: list[str] | None = None, command: Any = None) -> None:
    """Entry point: run the app on ``args`` (default ``sys.argv[1:]``), turning library
    errors into a message and exit code 2. ``command``: the app as a click command, when
    the caller has already built it (typer rebuilds it on every call otherwise)."""
    try:
        if command is None:
            app(args, standalone_mode=False)
        else:
            command.main(args, prog_name="semreg", standalone_mode=False)
    except SemregError as exc:
        typer.secho(f"error: {exc}", err=True, fg=typer.colors.RED)
        sys.exit(2)
    except typer.Abort:
        sys.exit(1)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.TyperException as exc:
        # Usage errors (typer's bundled click): one line naming the flag, the value and what
        # is allowed, not the usage box or a traceback.
        fmt = getattr(exc, "format_message", None)
        if fmt is None:
            raise
        line = bad_value_line(exc) or " ".join(str(fmt()).split())
        typer.secho(f"error: {line}", err=True, fg=typer.colors.RED)
        sys.exit(int(getattr(exc, "exit_code", 2)))


def bad_value_line(exc: BaseException) -> str | None:
    """``--flag 'value' is not allowed; expected <what>`` for a value typer refused (a type
    or range error of an option), in the wording of the library's choice errors; None for
    other usage errors (unknown option, missing value), whose own message names the flag."""
    param = getattr(exc, "param", None)
    cause = exc.__cause__
    errors = getattr(cause, "errors", None)
    if param is None or not getattr(param, "opts", None) or not callable(errors):
        return None
    found = [e for e in errors() if "input" in e]
    if not found:
        return None
    flag = max(param.opts, key=len)
    return f"{flag} {str(found[0]['input'])!r} is not allowed; expected {_allowed(param)}"


def _allowed(param: Any) -> str:
    """What an option accepts, from its annotation and typer's ``min``/``max``."""
    descriptor = getattr(param, "type_descriptor", None)
    annotation = getattr(descriptor, "annotation", None)
    names: dict[Any, str] = {
        int: "an integer",
        float: "a number",
        bool: "true or false",
        str: "a string",
    }
    what = names.get(annotation, str(getattr(annotation, "__name__", "a valid value")))
    lo, hi = getattr(param, "min", None), getattr(param, "max", None)
    if lo is not None and hi is not None:
        return f"{what} in [{lo}, {hi}]"
    if lo is not None:
        return f"{what} >= {lo}"
    if hi is not None:
        return f"{what} <= {hi}"
    return what


if __name__ == "__main__":
    main()
