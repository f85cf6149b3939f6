"""Job files: every option of a command in a TOML file (``--config job.toml``), and the job
a result records so that ``layered3d rerun`` repeats it.

A job file holds flat keys named like the long options (``layers = 5``,
``image-plane-mm = 0``; underscores work too), the positional input as ``input``, and may
group them in tables (``[display]``), which are only for the reader. Values are TOML
scalars, lists for options taking several values (``baseline = [80, 80]``) and booleans for
flags. Options on the command line override the file. A key no option of the command has is
an error naming the key and its line; so is a value the option refuses. Every error in a job
file is a usage error (:class:`~layered3d.errors.UsageError`, exit code 2).

Paths in a job file are relative to the file's folder; a recorded job (``result.json`` →
``job``) holds absolute paths, so it runs again from anywhere.
"""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn

import tomli_w

from layered3d.errors import UsageError, UserError
from optimize.sidecar import SidecarError, parse_text

#: Version of the ``job`` entry of ``result.json``.
JOB_VERSION = 1

#: Keys whose values name files or folders (resolved against the job file's folder);
#: ``printer`` and ``input`` may instead name built-in profiles and scenes.
PATH_KEYS = frozenset({"input", "out", "poses", "from", "stack", "printer", "camera", "board", "photos",
                       "profile", "sidecar", "result"})

#: Destinations of ``-q``/``-v`` given after the command (``layered3d.cli``): output options,
#: not options of the job.
AFTER_COMMAND_DESTS = ("quiet_after", "verbose_after")

_NOT_OPTIONS = frozenset({"help", "config", "func", "command", *AFTER_COMMAND_DESTS})


@dataclass(frozen=True)
class Job:
    """One command and the options given to it (by a job file and on the command line).

    Attributes
    ----------
    command
        The subcommand, e.g. ``optimize``.
    options
        Option key (long option without ``--``, or ``input``) → value as written: a TOML
        value from a file, the command line's strings; paths absolute.
    threads
        Numba threads of the run (float sums depend on them: a rerun uses the same count);
        ``None``: the current count, read when the job is written (numba is loaded by then,
        and a command that writes no job never loads it for this).
    """

    command: str
    options: dict[str, object] = field(default_factory=dict)
    threads: int | None = None

    def to_dict(self) -> dict:
        """JSON-ready (``result.json`` → ``job``)."""
        threads = self.threads
        if threads is None:
            import numba

            threads = int(numba.get_num_threads())
        return {"version": JOB_VERSION, "command": self.command, "options": dict(self.options),
                "threads": threads}

    @classmethod
    def from_dict(cls, data: object, source: str = "result.json") -> Job:
        """Read :meth:`to_dict`'s output; ``UserError`` naming ``source`` if it is not one."""
        if not isinstance(data, dict) or not isinstance(data.get("options"), dict) \
                or not isinstance(data.get("command"), str):
            raise UserError(f"{source}: 'job' must hold a command and its options")
        version = data.get("version")
        if version != JOB_VERSION:
            raise UserError(f"{source}: job version {version!r} is not supported "
                            f"(this layered3d reads version {JOB_VERSION})")
        threads = data.get("threads", 1)
        if not isinstance(threads, int) or threads < 1:
            raise UserError(f"{source}: job threads must be an integer >= 1, got {threads!r}")
        return cls(data["command"], dict(data["options"]), threads)


def job_toml(job: dict) -> str:
    """A recorded job (:meth:`Job.to_dict`) as a job file for ``--config`` (its ``out`` left
    out: a new run names its own)."""
    options = {k: v for k, v in job["options"].items() if k != "out"}
    return (f"# layered3d {job['command']} job, recorded with its result; run it again with\n"
            f"#   layered3d {job['command']} --config job.toml --out NEW_DIR\n"
            f"# (or: layered3d rerun RESULT_DIR). Paths are absolute.\n" + tomli_w.dumps(options))


def option_key(action: argparse.Action) -> str:
    """The job-file key of an option: its first long option without ``--`` (or the
    positional's name)."""
    longs = [s for s in action.option_strings if s.startswith("--")]
    return longs[0][2:] if longs else action.dest


def _actions(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {option_key(a): a for a in parser._actions if a.dest not in _NOT_OPTIONS
            and not isinstance(a, argparse._HelpAction)}


def _key_lines(text: str) -> dict[str, int]:
    """Line (1-based) of the first assignment of every key (table prefixes dropped)."""
    lines: dict[str, int] = {}
    pattern = re.compile(r"""^\s*(?:"([^"]+)"|'([^']+)'|([A-Za-z0-9_.-]+))\s*=""")
    for number, line in enumerate(text.splitlines(), start=1):
        m = pattern.match(line)
        if m:
            key = (m.group(1) or m.group(2) or m.group(3)).split(".")[-1]
            lines.setdefault(_normal(key), number)
    return lines


def _normal(key: str) -> str:
    return key.replace("_", "-")


@dataclass(frozen=True)
class JobFile:
    """A job file read: its flat ``values`` (normalised keys), each key's ``lines`` and the
    ``path``."""

    path: Path
    values: dict[str, object]
    lines: dict[str, int]

    def where(self, key: str) -> str:
        """``path:line`` of ``key``."""
        line = self.lines.get(key)
        return f"{self.path}:{line}" if line else str(self.path)


def read_job_file(path: str | os.PathLike) -> JobFile:
    """Read a TOML job file into flat option values (tables only group them).

    Raises
    ------
    UsageError
        If the file cannot be read or parsed, nests tables more than one level, or sets a
        key twice.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"job file {p}: {exc.strerror or exc}") from None
    try:
        data = parse_text(text, "toml", f"job file {p}")
    except SidecarError as exc:  # a syntax error (naming its line and column), NaN or inf
        raise UsageError(str(exc)) from None
    lines = _key_lines(text)
    values: dict[str, object] = {}
    for key, value in data.items():
        items = value.items() if isinstance(value, dict) else [(key, value)]
        for k, v in items:
            k = _normal(k)
            if isinstance(v, dict):
                raise UsageError(f"{p}:{lines.get(k, '?')}: table '{k}' inside table '{key}': "
                                "a job file groups options in one level of tables at most")
            if k in values:
                raise UsageError(f"{p}:{lines.get(k, '?')}: key '{k}' is set twice")
            values[k] = v
    return JobFile(p, values, lines)


def _text(key: str, value: object, where: str) -> str:
    if isinstance(value, bool | dict | list):
        raise UsageError(f"{where}: '{key}' takes a value, got {value!r}")
    return str(value)


def _convert(action: argparse.Action, key: str, value: object, where: str) -> object:
    """``value`` as the parser would have made it from the command line."""
    if isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction):
        if not isinstance(value, bool):
            raise UsageError(f"{where}: '{key}' is a flag: true or false, got {value!r}")
        return value if isinstance(action, argparse._StoreTrueAction) else not value
    nargs = action.nargs
    many = nargs in ("+", "*") or isinstance(nargs, int)
    if many:
        items = value if isinstance(value, list) else [value]
        if isinstance(nargs, int) and len(items) != nargs:
            raise UsageError(f"{where}: '{key}' takes {nargs} values, got {len(items)}")
        if nargs == "+" and not items:
            raise UsageError(f"{where}: '{key}' takes at least one value")
    elif isinstance(value, list):
        raise UsageError(f"{where}: '{key}' takes one value, got a list")
    else:
        items = [value]
    out = []
    for item in items:
        text = _text(key, item, where)
        try:
            v = action.type(text) if callable(action.type) else text
        except (argparse.ArgumentTypeError, ValueError, TypeError) as exc:
            raise UsageError(f"{where}: '{key}': {exc}") from None
        if action.choices is not None and v not in action.choices:
            raise UsageError(f"{where}: '{key}' must be one of "
                            f"{', '.join(map(str, action.choices))}, got {item!r}")
        out.append(v)
    return out if many else out[0]


def _resolved(key: str, value: object, base: Path) -> object:
    """``value`` with a relative path made absolute against ``base`` (built-in names kept)."""
    if key not in PATH_KEYS or not isinstance(value, str) or value.startswith("sample:"):
        return value
    p = Path(value).expanduser()
    if p.is_absolute():
        return str(p)
    candidate = base / p
    builtin_name = key == "printer" and not candidate.exists() and "/" not in value \
        and not value.endswith(".toml")
    if builtin_name:  # a built-in printer profile, not a file
        return value
    return str(candidate.resolve())  # a file that does not exist is reported by its full path


def _converted(parser: argparse.ArgumentParser, values: Mapping[str, object],
               where: Mapping[str, str], command: str) -> dict[str, tuple[argparse.Action, object]]:
    """Per normalised key of ``values``: its option's action and the value converted and
    checked as the command line would (``UsageError`` for an unknown key or a refused value)."""
    actions = _actions(parser)
    out: dict[str, tuple[argparse.Action, object]] = {}
    for key, value in values.items():
        k = _normal(key)
        if k not in actions:
            raise UsageError(f"{where.get(k, 'job')}: unknown key '{k}' (no option of "
                             f"layered3d {command or parser.prog.split()[-1]})")
        out[k] = (actions[k], _convert(actions[k], k, value, where.get(k, "job")))
    return out


def apply_job(parser: argparse.ArgumentParser, values: dict[str, object],
              where: dict[str, str] | None = None, command: str = "") -> None:
    """Make ``values`` (job-file keys → values) the defaults of ``parser``'s options, so that
    the command line still overrides them; a positional or required option given here becomes
    optional. ``where[key]`` names the source of each key in errors (``file:line``).

    Raises
    ------
    UsageError
        For a key that is no option of the command, or a value the option refuses.
    """
    for action, converted in _converted(parser, values, where or {}, command).values():
        if not action.option_strings:  # the positional input: optional now
            action.nargs = "?"
        action.required = False
        action.default = converted
        parser.set_defaults(**{action.dest: converted})


def options_namespace(parser: argparse.ArgumentParser, values: Mapping[str, object],
                      where: str = "options", command: str = "") -> argparse.Namespace:
    """The namespace ``parser`` would give for a command line holding exactly ``values``
    (job-file keys → values, as a job file or a form holds them), without parsing one: each
    value converted and checked by its option's own type and choices (as :func:`apply_job`
    does), every other option at its default; a required option left out is ``None`` (the
    command line insists on ``--out``; whoever runs the job checks what it needs). ``where``
    names the source in errors.

    Raises
    ------
    UsageError
        For a key that is no option of the command, a value the option refuses, or the
        positional input missing.
    """
    given = {action.dest: value for action, value in
             _converted(parser, values, dict.fromkeys(map(_normal, values), where),
                        command).values()}
    ns = argparse.Namespace(**parser._defaults)
    for a in parser._actions:
        if a.dest in _NOT_OPTIONS or a.dest == argparse.SUPPRESS \
                or isinstance(a, argparse._HelpAction):
            continue
        if a.dest in given:
            setattr(ns, a.dest, given[a.dest])
        elif not a.option_strings and a.nargs not in ("?", "*"):
            raise UsageError(f"{where}: '{option_key(a)}' is required "
                             f"(layered3d {command or parser.prog.split()[-1]})")
        elif isinstance(a.default, str) and callable(a.type):  # as argparse converts it
            setattr(ns, a.dest, a.type(a.default))
        else:
            setattr(ns, a.dest, a.default)
    return ns


class _Unparsed(Exception):
    """The command line does not parse (the real parse reports it)."""


def _refuse(message: str) -> NoReturn:
    raise _Unparsed(message)


def given_options(parser: argparse.ArgumentParser, argv: Sequence[str]) -> dict[str, object]:
    """The options ``argv`` gives to ``parser`` as written (strings; ``True`` for flags):
    job-file keys → values, defaults left out (nothing for a request of the help, which the
    real parse prints)."""
    head = list(argv)[:list(argv).index("--")] if "--" in argv else list(argv)
    if "-h" in head or "--help" in head:
        return {}
    saved = [(a, a.type, a.choices, a.default, a.required, a.nargs) for a in parser._actions]
    defaults = parser._defaults
    try:
        for a in parser._actions:
            a.type = None
            a.choices = None
            a.default = argparse.SUPPRESS
            a.required = False
            if not a.option_strings and a.nargs is None:
                a.nargs = "?"
        parser._defaults = {}
        parser.error = _refuse  # type: ignore[method-assign]  # the real parse reports errors
        ns, _rest = parser.parse_known_args(list(argv))
    except _Unparsed:
        return {}  # malformed: the real parse says what is wrong, with the real usage line
    finally:
        for a, t, c, d, r, n in saved:
            a.type, a.choices, a.default, a.required, a.nargs = t, c, d, r, n
        parser._defaults = defaults
        del parser.error
    by_dest = {a.dest: option_key(a) for a in parser._actions}
    return {by_dest[dest]: value for dest, value in vars(ns).items()
            if dest in by_dest and dest not in _NOT_OPTIONS}


def _native(value: object) -> object:
    """Command-line strings that are numbers as TOML numbers (for the recorded job; the value
    the option gets is the same, as options convert ``str(value)``)."""
    if isinstance(value, list):
        return [_native(v) for v in value]
    if not isinstance(value, str):
        return value
    for kind in (int, float):
        try:
            number = kind(value)
        except ValueError:
            continue
        return number if str(number) == value else value
    return value


def config_path(argv: Sequence[str]) -> str | None:
    """The value of ``--config`` in ``argv`` (``--config F`` or ``--config=F``), or ``None``."""
    for i, token in enumerate(argv):
        if token == "--":
            break
        if token == "--config" and i + 1 < len(argv):
            return argv[i + 1]
        if token.startswith("--config="):
            return token.split("=", 1)[1]
    return None


def prepare_job(parser: argparse.ArgumentParser, command: str, argv: Sequence[str]) -> Job:
    """Apply ``--config`` (if ``argv`` has one) to ``parser`` and return the job: the file's
    options overridden by those ``argv`` gives, paths absolute (the file's relative to its
    folder, the command line's to the working directory)."""
    options: dict[str, object] = {}
    path = config_path(argv)
    if path is not None:
        job_file = read_job_file(path)
        base = job_file.path.resolve().parent
        where = {k: job_file.where(k) for k in job_file.values}
        values = {k: _resolved(k, v, base) for k, v in job_file.values.items()}
        apply_job(parser, values, where, command)
        options.update(values)
    cwd = Path.cwd()
    for key, value in given_options(parser, argv).items():
        options[key] = _resolved(key, _native(value), cwd)
    return Job(command, options)
