"""User errors of the ``auv-formation`` command line: one line on stderr, exit status 2, no traceback.

A subcommand raises :class:`UserError` (a ``ValueError``) for anything the user can fix by changing the
command: a misspelt name, a flag value out of range, an output folder that cannot be written.
:func:`run_cli` runs a subcommand's body, prints ``<prog>: error: <message>`` as one line and returns 2.
``--debug`` (``auv-formation --debug <command> ...``) or ``AUV_FORMATION_DEBUG=1`` re-raises instead, so
the traceback is shown.

The checks below build messages that name the argument, the allowed values and, for a misspelt name, the
closest valid spelling (``difflib.get_close_matches``). :func:`as_user_error` turns the ``ValueError`` /
``TypeError`` that config validation raises while arguments are handled into a :class:`UserError`.
"""

from __future__ import annotations

import argparse
import difflib
import os
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

__all__ = [
    "DEBUG_ENV",
    "USAGE_ERROR",
    "ArgumentParser",
    "UserError",
    "as_user_error",
    "check_choice",
    "check_readable_file",
    "check_suffix",
    "check_writable_dir",
    "close_matches",
    "closest",
    "debug_enabled",
    "debug_mode",
    "did_you_mean",
    "run_cli",
]

DEBUG_ENV = "AUV_FORMATION_DEBUG"
USAGE_ERROR = 2  # exit status of a user error (argparse's convention)
_DEBUG = [False]  # set by ``auv-formation --debug`` for the duration of the command


class UserError(ValueError):
    """A mistake in what the user asked for; the message says what to fix (printed as one line)."""


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage errors raise :class:`UserError` (one line, exit 2)
    instead of printing the usage block and exiting; ``--help`` still prints and exits 0."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UserError(f"{message}{self._flag_hint(message)} (see '{self.prog} --help')")

    def _flag_hint(self, message: str) -> str:
        """``; did you mean '--seeds'?`` for the first misspelt flag of an "unrecognized arguments" message."""
        if not message.startswith("unrecognized arguments:"):
            return ""
        flags = [f for f in self._option_string_actions if f.startswith("--")]
        for word in message.split(":", 1)[1].split():
            if word.startswith("--"):
                hint = did_you_mean(word.split("=", 1)[0], flags)
                if hint:
                    return hint
        return ""


def debug_enabled() -> bool:
    """``--debug`` was given, or ``AUV_FORMATION_DEBUG`` is set to something other than "", "0", "false"."""
    env = os.environ.get(DEBUG_ENV, "").strip().lower()
    return _DEBUG[0] or env not in ("", "0", "false", "no", "off")


@contextmanager
def debug_mode(enabled: bool) -> Iterator[None]:
    """Within the block, user errors re-raise (full traceback) when ``enabled``."""
    old = _DEBUG[0]
    _DEBUG[0] = old or enabled
    try:
        yield
    finally:
        _DEBUG[0] = old


def one_line(text: str) -> str:
    """The message on a single line (newlines and runs of spaces become one space)."""
    return " ".join(str(text).split())


def _exit_status(code: object) -> int:
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(one_line(str(code)), file=sys.stderr)  # SystemExit("message"): Python prints it and exits 1
    return 1


def run_cli(prog: str, body: Callable[[list[str]], int | None], argv: Sequence[str] | None = None) -> int:
    """Run ``body(argv)``; a :class:`UserError` becomes one stderr line ``<prog>: error: ...`` and status 2
    (re-raised under ``--debug``); ``SystemExit`` (``--help``) becomes its status. Returns the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        return int(body(args) or 0)
    except UserError as exc:
        if debug_enabled():
            raise
        print(f"{prog}: error: {one_line(str(exc))}", file=sys.stderr)
        return USAGE_ERROR
    except SystemExit as exc:
        return _exit_status(exc.code)


@contextmanager
def as_user_error(what: str | None = None) -> Iterator[None]:
    """Turn ``ValueError`` / ``TypeError`` raised in the block (config validation of user input) into a
    :class:`UserError`, prefixed with ``what`` (e.g. ``"--scenario lossy"``) when given."""
    try:
        yield
    except UserError:
        raise
    except (ValueError, TypeError) as exc:
        message = one_line(str(exc)) or type(exc).__name__
        raise UserError(f"{what}: {message}" if what else message) from exc


def close_matches(value: object, allowed: Iterable[str], n: int = 1, cutoff: float = 0.6,
                  prefixes: bool = False) -> list[str]:
    """The (at most ``n``) allowed spellings closest to ``value``, best first: the project's one "did you
    mean" matcher. Case-insensitive: an exact match but for case comes first, then ``difflib``'s ratio
    above ``cutoff``; with ``prefixes``, when nothing is that close, the allowed names that start with
    ``value`` or that it starts with (a truncation such as "rgb" for "rgb_array"). Not a string: none."""
    if not isinstance(value, str):
        return []
    lowered = {str(a).lower(): str(a) for a in allowed}
    key = value.strip().lower()
    if key in lowered:
        return [lowered[key]]
    close = difflib.get_close_matches(key, list(lowered), n=n, cutoff=cutoff)
    if not close and prefixes and key:
        close = [a for a in lowered if a.startswith(key) or key.startswith(a)][:n]
    return [lowered[c] for c in close]


def closest(value: str, allowed: Iterable[str]) -> str | None:
    """The allowed spelling closest to ``value`` (:func:`close_matches`, cutoff 0.5), or None."""
    matches = close_matches(str(value), allowed, n=1, cutoff=0.5)
    return matches[0] if matches else None


def did_you_mean(value: object, allowed: Iterable[str], n: int = 1, cutoff: float = 0.5) -> str:
    """``"; did you mean 'x'?"`` (``'x' or 'y'`` with ``n`` > 1) for a misspelt ``value``, ``""`` when nothing
    is close or ``value`` is already allowed."""
    guesses = [g for g in close_matches(value, allowed, n=n, cutoff=cutoff) if g != value]
    return f"; did you mean {' or '.join(map(repr, guesses))}?" if guesses else ""


def check_choice(arg: str, value: str, allowed: Iterable[str]) -> str:
    """``value`` if it is one of ``allowed``; else a :class:`UserError` naming ``arg``, the allowed
    values and the closest one."""
    options = [str(a) for a in allowed]
    if value in options:
        return value
    raise UserError(f"{arg} {value!r} is not one of: {', '.join(options)}{did_you_mean(value, options)}")


def check_suffix(arg: str, path: str | os.PathLike, allowed: Sequence[str]) -> Path:
    """``path`` as a Path if its extension (case-insensitive) is one of ``allowed`` (".gif", ...)."""
    p = Path(path)
    if p.suffix.lower() not in {s.lower() for s in allowed}:
        got = f"extension {p.suffix!r}" if p.suffix else "no extension"
        raise UserError(f"{arg} {str(p)!r} has {got}; allowed extensions: {', '.join(allowed)}")
    return p


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_writable_dir(arg: str, path: str | os.PathLike) -> Path:
    """``path`` as a Path if it is, or can be created as, a folder we can write into; else a
    :class:`UserError` saying why (a file in the way, no permission, a read-only file system).

    Nothing is created: the nearest existing ancestor is probed with a temporary file."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{arg} {str(p)!r} is a file, not a folder; give a folder path")
    base = _nearest_existing(p)
    if not base.is_dir():
        raise UserError(f"{arg} {str(p)!r} cannot be created: {str(base)!r} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=base):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise UserError(f"{arg} {str(p)!r} is not writable: cannot create a file in {str(base)!r} ({reason}); "
                        "choose a folder you can write to") from exc
    return p


def check_readable_file(arg: str, path: str | os.PathLike) -> Path:
    """``path`` as a Path if it is an existing, readable file; else a :class:`UserError`."""
    p = Path(path)
    if not p.is_file():
        why = "is a folder" if p.is_dir() else "does not exist"
        raise UserError(f"{arg} {str(p)!r} {why}; give the path of an existing file")
    if not os.access(p, os.R_OK):
        raise UserError(f"{arg} {str(p)!r} is not readable (permission denied)")
    return p
