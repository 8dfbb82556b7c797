"""mkdocs hook: reference tables generated from the code, so they are written once.

Markers in a page's Markdown are replaced when the site is built:

- `<!-- robot-file-types -->`: the robot types (`ROBOT_TYPES`), the first paragraph of
  each parser's docstring and the built-in files of each type.
- `<!-- robot-file-keys: TYPE -->`: one table per table of a robot file of that type
  (the top level, `[rod]`, `[[tubes]]`, …), read from the schema in
  `ctr_jax/robot_files/`: key, kind, range check, default, meaning. The meanings come
  from `robot_file_keys.py` beside this file; a key without one, or a description of
  a key the schema does not have, is a warning (an error under `--strict`).
- `<!-- builtin-robots -->`: the built-in robots, as `ctr-jax robots` lists them.
- `<!-- result-codes -->`: the members of `ctr_jax.Result` with their messages.
- `<!-- ctr-jax-cli: COMMAND -->`: usage, description and options of one subcommand
  of the argparse parser (`ctr_jax.cli.build_parser`); `ctr-jax` itself gives the
  top-level usage and the list of commands, and `others` every subcommand that no
  other marker on the page placed.

How the schema is read. Most key specifications (`Key` objects) live inside the
parsers' functions, so the hook records them: it wraps `check_table` and
`check_top_level` in the `ctr_jax.robot_files` modules and parses every built-in robot
file (and a few edited copies that reach optional tables), keeping each table name and
the specification it was checked against. The model constructors are replaced by stubs
while it does so (nothing is built or compiled); if a parser needs a real model, that
file is parsed again without stubs. Everything is restored afterwards.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import importlib.util
import inspect
import logging
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger("mkdocs.hooks.reference_tables")

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent

TYPES_MARKER = re.compile(r"<!--\s*robot-file-types\s*-->")
KEYS_MARKER = re.compile(r"<!--\s*robot-file-keys:\s*([\w-]+)\s*-->")
BUILTINS_MARKER = re.compile(r"<!--\s*builtin-robots\s*-->")
RESULTS_MARKER = re.compile(r"<!--\s*result-codes\s*-->")
CLI_MARKER = re.compile(r"<!--\s*ctr-jax-cli:\s*([\w-]+)\s*-->")

USAGE_COLUMNS = 88


def _import_checkout() -> None:
    """Document the checkout the site is built from, installed or not."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))


def _descriptions():
    spec = importlib.util.spec_from_file_location("_robot_file_keys", HERE / "robot_file_keys.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _cell(text: Any) -> str:
    return str(text).replace("|", r"\|").replace("\n", " ")


# --------------------------------------------------------------------------------------
# Robot files: recording the schema


@dataclass
class _Type:
    name: str
    top: list[str] = field(default_factory=list)  # allowed top-level keys, in order
    top_spec: dict[str, Any] = field(default_factory=dict)  # Keys checked at top level
    tables: dict[str, dict[str, Any]] = field(default_factory=dict)  # name -> spec
    defaults: dict[tuple[str, str], set[str]] = field(default_factory=dict)
    required: dict[str, bool] = field(default_factory=dict)  # top keys outside specs
    choices: dict[str, tuple[str, ...]] = field(default_factory=dict)
    examples: list[str] = field(default_factory=list)
    doc: str = ""


def _table_name(raw: str) -> str:
    """`"tubes[0].precurvature"` -> `"[tubes.precurvature]"`, `"rod.sections[1]"` ->
    `"[[rod.sections]]"`, `"rod"` -> `"[rod]"`, `""` -> `""` (the top level)."""
    if not raw:
        return ""
    array = raw.endswith("]")
    name = re.sub(r"\[\d+\]", "", raw)
    return f"[[{name}]]" if array else f"[{name}]"


def _arg(args, kwargs, index, name):
    return args[index] if len(args) > index else kwargs.get(name)


class _Recorder:
    def __init__(self, rf):
        self.rf = rf
        self.events: list[tuple] = []
        self._patches: list[tuple[Any, str, Any]] = []

    def _set(self, module, name, value):
        self._patches.append((module, name, getattr(module, name)))
        setattr(module, name, value)

    def install(self, stub_models: bool):
        from ctr_jax._core.problem import AbstractRobotModel

        prefix = self.rf.__name__
        modules = [m for n, m in list(sys.modules.items())
                   if m is not None and (n == prefix or n.startswith(prefix + "."))]
        for module in modules:
            check_table = getattr(module, "check_table", None)
            if callable(check_table):
                def recording_check_table(*args, _orig=check_table, **kwargs):
                    spec = _arg(args, kwargs, 1, "spec")
                    self.events.append(("table", kwargs.get("table", ""), spec))
                    return _orig(*args, **kwargs)
                self._set(module, "check_table", recording_check_table)
            check_top_level = getattr(module, "check_top_level", None)
            if callable(check_top_level):
                def recording_top_level(*args, _orig=check_top_level, **kwargs):
                    self.events.append(("top", tuple(_arg(args, kwargs, 1, "allowed"))))
                    return _orig(*args, **kwargs)
                self._set(module, "check_top_level", recording_top_level)
            if not stub_models:
                continue
            for name, value in list(vars(module).items()):
                model_class = isinstance(value, type) and issubclass(value, AbstractRobotModel)
                builder = (name in ("make_robot", "rod_from_table", "check_route")
                           and callable(value))
                if model_class or builder:
                    self._set(module, name, lambda *args, **kwargs: None)

    def restore(self):
        for module, name, value in reversed(self._patches):
            setattr(module, name, value)
        self._patches.clear()

    def parse(self, data, source):
        """Parse `data` with the recording wrappers; returns the events, or raises."""
        for stub in (True, False):
            self.events = []
            self.install(stub_models=stub)
            try:
                self.rf.robot_from_dict(copy.deepcopy(data), source=source)
                return self.events
            except self.rf.RobotFileError:
                if not stub:
                    raise
            finally:
                self.restore()
        raise AssertionError("unreachable")


_PROBE = "\x00probe"


def _precurvature_probe(data):
    """A concentric-tube file whose first tube has a `[precurvature]` table."""
    tube = data["tubes"][0]
    value = tube.pop("curvature", 1.0)
    tube["precurvature"] = {"kind": "constant", "curvature": value}
    return data


# type -> edits of a built-in file of that type that reach optional tables.
PROBES = {
    "concentric_tube": [_precurvature_probe],
    "concentric_tendon": [_precurvature_probe],
}


def _record(events, entry: _Type):
    for event in events:
        if event[0] == "top":
            for key in event[1]:
                if key not in entry.top:
                    entry.top.append(key)
            continue
        _, raw, spec = event
        name = _table_name(raw)
        target = entry.top_spec if name == "" else entry.tables.setdefault(name, {})
        for key, k in spec.items():
            target.setdefault(key, k)
            entry.defaults.setdefault((name, key), set()).add(repr(k.default))


def _probe_top_level(recorder, entry: _Type, data, source):
    """Required-ness and allowed values of top-level keys that no `Key` describes."""
    rf = recorder.rf
    table_keys = {n.strip("[]").split(".")[0] for n in entry.tables}
    for key in entry.top:
        if key in entry.top_spec:
            continue
        trial = copy.deepcopy(data)
        present = trial.pop(key, None) is not None
        if present:
            try:
                recorder.parse(trial, source)
                entry.required[key] = False
            except rf.RobotFileError as e:
                entry.required[key] = "missing" in str(e) and key in str(e)
        else:
            entry.required.setdefault(key, False)
        if key in table_keys:
            continue
        trial = copy.deepcopy(data)
        trial[key] = _PROBE
        try:
            recorder.parse(trial, source)
        except rf.RobotFileError as e:
            match = re.search(r"must be one of (.+)$", str(e))
            if match:
                entry.choices[key] = tuple(c.strip() for c in match.group(1).split(","))


def collect_schema():
    """Every robot type with its tables and keys, recorded from the parsers."""
    _import_checkout()
    import ctr_jax.robot_files as rf

    for target in rf.ROBOT_TYPES.values():
        importlib.import_module(target.split(":")[0])
    recorder = _Recorder(rf)
    types: dict[str, _Type] = {}
    builtins = {}
    for name in rf.builtin_robots():
        data = rf.read_toml(rf.resolve_robot_path(name))
        builtins.setdefault(data.get("type"), []).append((name, data))
    for kind, target in rf.ROBOT_TYPES.items():
        entry = types[kind] = _Type(kind)
        module_name, fn_name = target.split(":")
        parser = getattr(importlib.import_module(module_name), fn_name)
        doc = inspect.getdoc(parser) or ""
        first = doc.split("\n\n")[0].replace("\n", " ")
        entry.doc = re.sub(r"^`type = \"[\w]+\"`:\s*", "", first)
        files = builtins.get(kind, [])
        entry.examples = [name for name, _ in files]
        for name, data in files:
            _record(recorder.parse(data, name), entry)
            for probe in PROBES.get(kind, []):
                try:
                    _record(recorder.parse(probe(copy.deepcopy(data)), name), entry)
                except (rf.RobotFileError, KeyError, IndexError, TypeError):
                    log.info("robot-file probe %s on %s did not apply", probe.__name__, name)
        if files:
            _probe_top_level(recorder, entry, files[0][1], files[0][0])
        if "type" not in entry.top:
            entry.top.insert(0, "type")
            entry.required["type"] = True
            entry.choices["type"] = (kind,)
    return types


# --------------------------------------------------------------------------------------
# Robot files: rendering

_KIND_TEXT = {
    "number": "number",
    "integer": "integer",
    "string": "string",
    "bool": "true or false",
    "vector3": "3 numbers",
    "vector": "list of numbers",
    "matrix3": "3×3 numbers",
    "table": "table",
    "tables": "array of tables",
}

_PROBE_VALUES = {
    "number": [-1.0, -0.5, 0.0, 0.5, 1.0, 1e3],
    "integer": [-1, 0, 1],
    "vector": [[], [0.0], [0.0, 0.0], [0.0, 0.0, 0.0]],
    "vector3": [[0.0, 0.0, 0.0], [-1.0, -1.0, -1.0]],
}

_CHECK_TEXT = {"must be positive": "> 0", "must be non-negative": "≥ 0"}


def _check_text(k) -> str:
    if k.check is None:
        return ""
    found = []
    for value in _PROBE_VALUES.get(k.kind, []):
        try:
            why = k.check(value)
        except Exception:  # a check that assumes another kind of value
            continue
        if why and why not in found:
            found.append(why)
    return ", ".join(_CHECK_TEXT.get(why, why) for why in found)


def _value_text(value) -> str:
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, float | int):
        return f"`{value:g}`"
    if isinstance(value, list):
        if not value:
            return "none"
        return "`[" + ", ".join(_value_text(v).strip("`") for v in value) + "]`"
    return f"`{value!r}`"


class _Renderer:
    def __init__(self, types, descriptions, page):
        self.types = types
        self.meanings = descriptions.DESCRIPTIONS
        self.defaults = descriptions.DEFAULTS
        self.kinds = getattr(descriptions, "KINDS", {})
        self.page = page
        self.shown: dict[tuple, str] = {}  # signature -> where it was shown

    def warn(self, message):
        log.warning("%s: %s", self.page, message)

    def _meaning(self, table, key, k=None):
        text = ""
        for attr in ("description", "doc", "help"):
            text = getattr(k, attr, None) or text
        if not text:
            text = self.meanings.get(table, {}).get(key, "")
        if not text:
            self.warn(f"robot-file key {table or 'top level'} {key!r} has no description "
                      f"(add it to docs/hooks/robot_file_keys.py)")
        return text

    def _row(self, entry, table, key, k):
        where = table or f"type = {entry.name}"
        if k is None:  # a top-level key outside the Key specifications
            sub = [n for n in entry.tables if n.strip("[]").split(".")[0] == key]
            kind = (self.kinds.get((where, key))
                    or ("table" if sub and not sub[0].startswith("[[") else "")
                    or ("array of tables" if sub else "string" if key in entry.choices else ""))
            if key in entry.choices:
                kind = ", ".join(f'`"{c}"`' for c in entry.choices[key])
            if entry.required.get(key):
                default = "required"
            else:
                default = self.defaults.get((where, key), "—")
            return key, kind, default, self._meaning(where, key)
        kind = _KIND_TEXT.get(k.kind, k.kind)
        if k.choices:
            kind = ", ".join(f'`"{c}"`' for c in k.choices)
        check = _check_text(k)
        if check:
            kind = f"{kind} {check}" if check[0] in "<>≥≤" else f"{kind}; {check}"
        if (where, key) in self.defaults:
            default = self.defaults[(where, key)]
        elif k.required:
            default = "required"
        elif len(entry.defaults.get((table, key), ())) > 1:
            self.warn(f"robot-file key {where} {key!r}: its default depends on the file; "
                      "say what it is in DEFAULTS in docs/hooks/robot_file_keys.py")
            default = "—"
        elif k.default is None:
            default = "—"
        else:
            default = _value_text(k.default)
        return key, kind, default, self._meaning(where, key, k)

    def _table(self, rows) -> list[str]:
        out = ["| key | kind | default | meaning |", "| --- | --- | --- | --- |"]
        for key, kind, default, meaning in rows:
            out.append(f"| `{key}` | {_cell(kind)} | {_cell(default)} | {_cell(meaning)} |")
        return out

    def _check_extra(self, where, keys):
        for key in self.meanings.get(where, {}):
            if key not in keys:
                self.warn(f"docs/hooks/robot_file_keys.py describes {where} {key!r}, which "
                          "the schema does not have")

    def render_type(self, name) -> str:
        entry = self.types.get(name)
        if entry is None:
            self.warn(f"robot-file-keys marker for unknown type {name!r} "
                      f"(types: {', '.join(self.types)})")
            return ""
        if not entry.examples:
            self.warn(f"robot type {name!r} has no built-in robot file, so its keys cannot "
                      "be read; add one to ctr_jax/robots/")
            return ""
        where = f"type = {name}"
        out = [f"**Top level** (`type = \"{name}\"`):", ""]
        rows = [self._row(entry, "", key, entry.top_spec.get(key)) for key in entry.top]
        out += self._table(rows)
        self._check_extra(where, entry.top)
        for table, spec in self._ordered(entry):
            rows = [self._row(entry, table, key, k) for key, k in spec.items()]
            self._check_extra(table, spec)
            signature = (tuple(rows),)
            out.append("")
            if signature in self.shown:
                out.append(f"**`{table}`**: the keys of {self.shown[signature]} above.")
                continue
            self.shown[signature] = f"`{table}`"
            out += [f"**`{table}`**:", ""] + self._table(rows)
            if table == "[[tendons]]":
                out += self._routes()
        return "\n".join(out) + "\n"

    @staticmethod
    def _ordered(entry):
        """Tables in the order of their top-level keys, each before its sub-tables."""
        def key(item):
            index, (name, _) = item
            root = name.strip("[]").split(".")[0]
            rank = entry.top.index(root) if root in entry.top else len(entry.top)
            return rank, name.count("."), index
        return [item for _, item in sorted(enumerate(entry.tables.items()), key=key)]

    def _routes(self) -> list[str]:
        module = sys.modules.get("ctr_jax.robot_files.tendon")
        routes = getattr(module, "_ROUTE_KEYS", None)
        if not routes:
            return []
        out = ["", "The keys each `route` takes (besides `route` and `end`):", "",
               "| route | keys |", "| --- | --- |"]
        for route, keys in routes.items():
            out.append(f'| `"{route}"` | {", ".join(f"`{k}`" for k in keys) or "—"} |')
        return out

    def render_types(self) -> str:
        out = ["| `type` | what the file holds | built-in files |", "| --- | --- | --- |"]
        for name, entry in self.types.items():
            files = ", ".join(f"`{f}`" for f in entry.examples) or "—"
            out.append(f"| `\"{name}\"` | {_cell(entry.doc)} | {files} |")
        return "\n".join(out) + "\n"


def render_builtins() -> str:
    _import_checkout()
    from ctr_jax.cli import builtin_robot_lines

    out = ["| name | type | what it is |", "| --- | --- | --- |"]
    for line in builtin_robot_lines():
        match = re.match(r"^(\S+) +(\S+(?: \([^)]*\))?) *(.*)$", line)
        if match is None:
            log.warning("cannot read the built-in robot line %r", line)
            continue
        name, kind, about = match.groups()
        out.append(f"| `{name}` | {_cell(kind)} | {_cell(about)} |")
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------------------
# Result codes


def render_results(page) -> str:
    _import_checkout()
    from ctr_jax import Result

    items = getattr(Result, "_name_to_item", None)  # equinox.Enumeration's members
    if not items:
        log.warning("%s: cannot list the members of ctr_jax.Result", page)
        return ""
    out = ["| `Result.` | `sol.message` |", "| --- | --- |"]
    for name, item in items.items():
        message = _cell(Result[item]) or '`""` (the solve converged)'
        out.append(f"| `{name}` | {message} |")
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------------------
# Command line


def _subcommands(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            return [(name, p, helps.get(name, "")) for name, p in action.choices.items()]
    return []


def _usage(parser) -> str:
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(USAGE_COLUMNS)
    try:
        return parser.format_usage().strip()
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old


def _argument_rows(parser):
    formatter = parser._get_formatter()
    rows = []
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction | argparse._SubParsersAction):
            continue
        if action.help == argparse.SUPPRESS:
            continue
        if action.option_strings:
            metavar = formatter._get_default_metavar_for_optional(action)
            args = formatter._format_args(action, metavar) if action.nargs != 0 else ""
            name = ", ".join(action.option_strings) + (f" {args}" if args else "")
        else:
            metavar = formatter._get_default_metavar_for_positional(action)
            name = formatter._format_args(action, metavar)
        help_text = formatter._expand_help(action) if action.help else ""
        if action.choices is not None and "{" not in name:  # choices hidden by a metavar
            choices = ", ".join(f"`{c}`" for c in action.choices)
            help_text = f"{help_text} (one of {choices})" if help_text else f"one of {choices}"
        if action.required and action.option_strings:
            help_text = f"required; {help_text}"
        rows.append((name, help_text))
    return rows


def _command_section(name, parser, help_text) -> str:
    out = []
    description = parser.description or help_text
    if description:
        out += [description, ""]
    out += ["```text", _usage(parser), "```", ""]
    rows = _argument_rows(parser)
    if rows:
        out += ["| argument | meaning |", "| --- | --- |"]
        out += [f"| `{_cell(a)}` | {_cell(h)} |" for a, h in rows]
    return "\n".join(out) + "\n"


def render_cli(markdown: str, page) -> str:
    _import_checkout()
    from ctr_jax.cli import build_parser

    parser = build_parser()
    commands = _subcommands(parser)
    by_name = {name: (p, h) for name, p, h in commands}
    placed = set(CLI_MARKER.findall(markdown))

    def top() -> str:
        out = [parser.description or "", "", "```text", _usage(parser), "```", "",
               "| command | what it does |", "| --- | --- |"]
        out += [f"| [`{n}`](#ctr-jax-{n}) | {_cell(h)} |" for n, _, h in commands]
        return "\n".join(out) + "\n"

    def others() -> str:
        out = []
        for name, p, h in commands:
            if name not in placed:
                out += [f"### `ctr-jax {name}`", "", _command_section(name, p, h)]
        return "\n".join(out)

    def replace(match):
        name = match.group(1)
        if name == "ctr-jax":
            return top()
        if name == "others":
            return others()
        if name not in by_name:
            log.warning("%s: ctr-jax-cli marker for unknown command %r (commands: %s)",
                        page, name, ", ".join(by_name))
            return ""
        return _command_section(name, *by_name[name])

    return CLI_MARKER.sub(replace, markdown)


# --------------------------------------------------------------------------------------
# mkdocs events

_schema_cache: dict[str, Any] = {}


def on_page_markdown(markdown, page, config, files):
    where = page.file.src_uri
    if KEYS_MARKER.search(markdown) or TYPES_MARKER.search(markdown):
        if "types" not in _schema_cache:
            _schema_cache["types"] = collect_schema()
        renderer = _Renderer(_schema_cache["types"], _descriptions(), where)
        markdown = TYPES_MARKER.sub(lambda m: renderer.render_types(), markdown)
        markdown = KEYS_MARKER.sub(lambda m: renderer.render_type(m.group(1)), markdown)
    if BUILTINS_MARKER.search(markdown):
        markdown = BUILTINS_MARKER.sub(lambda m: render_builtins(), markdown)
    if RESULTS_MARKER.search(markdown):
        markdown = RESULTS_MARKER.sub(lambda m: render_results(where), markdown)
    if CLI_MARKER.search(markdown):
        markdown = render_cli(markdown, where)
    return markdown


def on_pre_build(config):
    # Each build (and each rebuild of `mkdocs serve`) reads the schema once.
    _schema_cache.clear()
