"""Every command's number options: a value of the wrong type, or below the option's minimum,
gives one stderr line naming the flag, the value and what is allowed, exit status 2, and
nothing on disk."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import typer.main

from semreg.cli import app, main

NUMBER = (int, float)


def _leaves(cmd: Any, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    subs = getattr(cmd, "commands", None)
    if subs is None:
        return [(path, cmd)]
    return [leaf for name, sub in sorted(subs.items()) for leaf in _leaves(sub, (*path, name))]


def _annotation(param: Any) -> Any:
    return getattr(getattr(param, "type_descriptor", None), "annotation", None)


def _filler(param: Any, folder: Path) -> list[str]:
    """Valid-looking values for a required parameter (paths inside ``folder``, never
    created: the command must fail on the bad option before it uses them)."""
    kind = _annotation(param)
    value = "1" if kind in NUMBER else str(folder / param.name)
    if not param.opts:  # an argument
        return [value]
    return [max(param.opts, key=len), value]


#: The app as a click command, built once (typer builds it on every call of the app).
COMMAND = typer.main.get_command(app)


def _cases() -> list[Any]:
    """Per command: a word for its first number option, and a value below the minimum of
    its first bounded one (every option is bounded the same way, through typer)."""
    out = []
    for path, cmd in _leaves(COMMAND):
        name = " ".join(path)
        numbers = [p for p in cmd.params if p.opts and _annotation(p) in NUMBER]
        if numbers:
            flag = max(numbers[0].opts, key=len)
            out.append(pytest.param(path, flag, "abc", None, id=f"{name} {flag} abc"))
        bounded = [p for p in numbers if getattr(p, "min", None) is not None]
        if bounded:
            p = bounded[0]
            lo, hi = p.min, getattr(p, "max", None)
            bad = str(lo - 1 if _annotation(p) is int else lo - 0.5)
            want = f"in [{lo}, {hi}]" if hi is not None else f">= {lo}"
            flag = max(p.opts, key=len)
            out.append(pytest.param(path, flag, bad, want, id=f"{name} {flag} {bad}"))
    return out


CASES = _cases()


def test_every_command_is_covered() -> None:
    commands = {c.values[0] for c in CASES}
    # the commands with number options, as registered: a new command with none is fine
    assert {("map",), ("demo",), ("dataset", "build"), ("classify", "train")} <= commands
    assert {("mapper", "train"), ("sim", "show"), ("sim", "record")} <= commands


@pytest.mark.parametrize(("path", "flag", "value", "minimum"), CASES)
def test_bad_number_one_line_exit_2_nothing_created(
    path: tuple[str, ...],
    flag: str,
    value: str,
    minimum: Any,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    cmd = COMMAND
    for name in path:
        cmd = cmd.commands[name]  # type: ignore[attr-defined]
    args = [*path, flag, value]  # the bad option first: click processes options in order
    for p in cmd.params:
        if p.required and flag not in p.opts:
            args += _filler(p, tmp_path)
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    with pytest.raises(SystemExit) as exit_:
        main(args, COMMAND)
    assert exit_.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    line = lines[0]
    assert f"{flag} {value!r} is not allowed; expected " in line, line
    if minimum is not None:
        assert line.endswith(minimum), line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cwd"] and not any(work.iterdir())
