"""A recorded fingerprint of each stage's code, so a change to it cannot silently reuse old caches.

A stage's cache key covers its parameters and its `version`, not its code (hashing the code into the
key would throw every cache away on each refactor). The gap this leaves: code that changes what a
stage outputs while nobody bumps `version`, after which the cache serves the old artifact. So the
code is fingerprinted here, the fingerprints are committed in `code_fingerprints.json`, and
`tests/test_fingerprint.py` fails when the code no longer matches the record until someone decides:
bump the version (output changed) or acknowledge that the output is unchanged. Either way one command
refreshes the record (docs/caching.md):

    python -m ved_data.stages.fingerprint --update --stage masks --bump        # output changed
    python -m ved_data.stages.fingerprint --update --stage masks --unchanged   # refactor only
    python -m ved_data.stages.fingerprint                                       # check all, exit 1 if stale

What counts as a stage's code: its own module and every `ved_data` module it imports, transitively
(imports anywhere in a module, including inside functions, are followed), except the few in
`NOT_FOLLOWED` (exceptions, the recipe reader: see there why). This is deliberately generous: a
change to a shared module (e.g. `perception/masks.py`, which `artifacts.py` imports) flags every
stage that reaches it, and each such stage needs its own decision. Each module is hashed as its
normalised source: parsed, docstrings removed, unparsed, so comments, docstrings and formatting do not
count, while any change to statements does. The stage's own `version = N` line is left out (the version
is recorded beside the fingerprint). Not followed: modules imported by a string at run time
(`importlib.import_module`), and third-party packages (their versions are pinned by uv.lock).
Everything here is static (no stage code is imported), so a module under edit cannot break the check.
"""

from __future__ import annotations

import argparse
import ast
import functools
import hashlib
import json
import logging
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

logger = logging.getLogger(__name__)

PACKAGE = "ved_data"
PACKAGE_ROOT = Path(__file__).resolve().parents[1]
RECORD_PATH = Path(__file__).resolve().with_name("code_fingerprints.json")
STAGES_INIT = "stages/__init__.py"
REFRESH_COMMAND = "python -m ved_data.stages.fingerprint --update --stage {stage} --bump|--unchanged"
#: Modules that are neither hashed nor followed, and why: they cannot change a stage's output unseen.
NOT_FOLLOWED = {
    "ved_data.errors": "exception classes: they change messages, not artifacts",
    "ved_data.recipe": "what a recipe gives a stage reaches its cache key through params()",
}


class FingerprintError(Exception):
    """The code or the record cannot be read (a syntax error, a merge conflict in the record)."""


@dataclass(frozen=True)
class StageCode:
    """Where a stage is defined: its name, its module (dotted), its class name and its version."""

    name: str
    module: str
    class_name: str
    version: int


@dataclass
class StageFingerprint:
    stage: str
    version: int
    fingerprint: str
    modules: dict[str, str] = field(default_factory=dict)  # package-relative path -> module hash

    def as_record(self) -> dict:
        return {"version": self.version, "fingerprint": self.fingerprint, "modules": dict(sorted(self.modules.items()))}


# ----------------------------------------------------------------------------------- source reading

def _module_file(module: str, package_root: Path) -> Path | None:
    """The file of a dotted `ved_data.*` module under package_root, or None when there is none."""
    parts = module.split(".")
    if parts[0] != PACKAGE:
        return None
    base = package_root.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _parse(path: Path) -> ast.Module:
    try:
        return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    except SyntaxError as error:
        raise FingerprintError(f"{path}: cannot be parsed ({error.msg}, line {error.lineno})") from error


def _dotted_name(path: Path, package_root: Path) -> str:
    relative = path.relative_to(package_root).with_suffix("")
    parts = [PACKAGE, *relative.parts]
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imported_modules(tree: ast.Module, module: str, is_package: bool, package_root: Path) -> set[str]:
    """The `ved_data` modules a module imports anywhere in its body (absolute and relative imports)."""
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            candidates = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = module.split(".") if is_package else module.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            # `from pkg import name`: name is a submodule, or an attribute of pkg itself.
            candidates = []
            for alias in node.names:
                submodule = f"{base}.{alias.name}"
                candidates.append(submodule if _module_file(submodule, package_root) else base)
        else:
            continue
        found.update(name for name in candidates
                     if name not in NOT_FOLLOWED and _module_file(name, package_root) is not None)
    return found


def _strip_docstrings(tree: ast.AST) -> None:
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                node.body = body[1:] or [ast.Pass()]


def _version_statement(class_def: ast.ClassDef) -> ast.stmt | None:
    for statement in class_def.body:
        targets = statement.targets if isinstance(statement, ast.Assign) else (
            [statement.target] if isinstance(statement, ast.AnnAssign) else [])
        if any(isinstance(t, ast.Name) and t.id == "version" for t in targets):
            return statement
    return None


def _class_def(tree: ast.Module, class_name: str, path: Path) -> ast.ClassDef:
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name == class_name:
            return node
    raise FingerprintError(f"{path}: class {class_name} not found")


def normalized_source(tree: ast.Module, drop_version_of: str | None = None) -> str:
    """The module's code without docstrings, comments or formatting (and without the stage's version line)."""
    tree = ast.parse(ast.unparse(tree))  # a private copy
    _strip_docstrings(tree)
    if drop_version_of is not None:
        class_def = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == drop_version_of)
        statement = _version_statement(class_def)
        if statement is not None:
            class_def.body = [s for s in class_def.body if s is not statement] or [ast.Pass()]
    return ast.unparse(tree)


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


@functools.lru_cache(maxsize=512)
def _module_digest(source: str, drop_version_of: str | None) -> str:
    """Hash of a module's normalised source (memoised: most stages share most modules)."""
    return _digest(normalized_source(ast.parse(source), drop_version_of))


# ----------------------------------------------------------------------------------- stages

def discover_stages(package_root: Path = PACKAGE_ROOT) -> list[StageCode]:
    """The stages listed in `ved_data/stages/__init__.py`'s STAGES tuple, read statically."""
    init_path = package_root / STAGES_INIT
    init = _parse(init_path)
    class_modules: dict[str, str] = {}
    for node in init.body:
        if isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                class_modules[alias.asname or alias.name] = node.module
    listed: list[str] = []
    for node in init.body:
        target = node.target if isinstance(node, ast.AnnAssign) else (
            node.targets[0] if isinstance(node, ast.Assign) and len(node.targets) == 1 else None)
        if isinstance(target, ast.Name) and target.id == "STAGES" and isinstance(node.value, ast.Tuple):
            listed = [call.func.id for call in node.value.elts
                      if isinstance(call, ast.Call) and isinstance(call.func, ast.Name)]
    if not listed:
        raise FingerprintError(f"{init_path}: no STAGES tuple of stage instances found")
    stages = []
    for class_name in listed:
        module = class_modules.get(class_name)
        path = _module_file(module, package_root) if module else None
        if path is None:
            raise FingerprintError(f"{init_path}: cannot find the module of {class_name}")
        class_def = _class_def(_parse(path), class_name, path)
        stages.append(StageCode(_stage_attribute(class_def, "name", path), module, class_name,
                                _stage_version(class_def)))
    return stages


def _stage_attribute(class_def: ast.ClassDef, attribute: str, path: Path) -> str:
    for statement in class_def.body:
        if isinstance(statement, ast.Assign) and any(isinstance(t, ast.Name) and t.id == attribute for t in statement.targets):
            if isinstance(statement.value, ast.Constant) and isinstance(statement.value.value, str):
                return statement.value.value
    raise FingerprintError(f"{path}: {class_def.name} has no literal `{attribute} = \"...\"`")


def _stage_version(class_def: ast.ClassDef) -> int:
    """The class's literal `version = N`; the base class default (1) when it sets none."""
    statement = _version_statement(class_def)
    if statement is None:
        return 1
    if not (isinstance(statement.value, ast.Constant) and isinstance(statement.value.value, int)):
        raise FingerprintError(f"{class_def.name}: `version` must be a literal integer")
    return statement.value.value


def stage_fingerprint(stage: StageCode, package_root: Path = PACKAGE_ROOT) -> StageFingerprint:
    """Hash the stage's module and the `ved_data` modules it reaches through imports."""
    stage_path = _module_file(stage.module, package_root)
    assert stage_path is not None
    hashes: dict[str, str] = {}
    pending = [stage_path]
    while pending:
        path = pending.pop()
        relative = path.relative_to(package_root).as_posix()
        if relative in hashes:
            continue
        tree = _parse(path)
        drop = stage.class_name if path == stage_path else None
        hashes[relative] = _module_digest(path.read_text(encoding="utf-8"), drop)
        module = _dotted_name(path, package_root)
        for imported in _imported_modules(tree, module, path.name == "__init__.py", package_root):
            pending.append(_module_file(imported, package_root))
    combined = _digest("\n".join(f"{path} {digest}" for path, digest in sorted(hashes.items())))
    return StageFingerprint(stage.name, stage.version, combined, hashes)


def current_fingerprints(package_root: Path = PACKAGE_ROOT) -> dict[str, StageFingerprint]:
    return {stage.name: stage_fingerprint(stage, package_root) for stage in discover_stages(package_root)}


# ----------------------------------------------------------------------------------- the record

def read_record(path: Path = RECORD_PATH) -> dict[str, dict]:
    """The committed record: stage name -> {version, fingerprint, modules}."""
    if not path.is_file():
        return {}
    text = path.read_text(encoding="utf-8")
    if re.search(r"^(<<<<<<<|=======|>>>>>>>)", text, re.MULTILINE):
        raise FingerprintError(
            f"{path} has merge-conflict markers: take either side (e.g. `git checkout --theirs {path.name}`), "
            f"then re-run `{REFRESH_COMMAND}` for each stage whose code changed")
    try:
        return json.loads(text)["stages"]
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise FingerprintError(f"{path} is not a fingerprint record ({error})") from error


def write_record(stages: dict[str, dict], path: Path = RECORD_PATH) -> None:
    payload = {
        "about": "Code fingerprints of each stage; refresh with "
                 "`python -m ved_data.stages.fingerprint --update --stage NAME --bump|--unchanged` (docs/caching.md).",
        "stages": {name: stages[name] for name in sorted(stages)},
    }
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)


def stale_stages(current: dict[str, StageFingerprint], record: dict[str, dict]) -> dict[str, str]:
    """Stage name -> what is wrong and what to do, for every stage whose code does not match the record."""
    problems: dict[str, str] = {}
    for name, now in current.items():
        recorded = record.get(name)
        if recorded is None:
            problems[name] = (f"stage {name!r} has no recorded fingerprint: run "
                              f"`python -m ved_data.stages.fingerprint --update --stage {name} --unchanged`")
            continue
        if recorded.get("fingerprint") == now.fingerprint and recorded.get("version") == now.version:
            continue
        changed = _changed_modules(recorded.get("modules", {}), now.modules)
        where = f" (changed: {', '.join(f'ved_data/{p}' for p in changed)})" if changed else ""
        if recorded.get("fingerprint") == now.fingerprint:
            problems[name] = (f"stage {name!r}: version is {now.version} but the record says "
                              f"{recorded.get('version')}; record it with "
                              f"`python -m ved_data.stages.fingerprint --update --stage {name} --bump`")
        elif recorded.get("version") == now.version:
            problems[name] = (
                f"stage {name!r}: its code changed{where} but its version is still {now.version}. "
                f"If its output changes, run `python -m ved_data.stages.fingerprint --update --stage {name} --bump` "
                f"(bumps `version` so old caches are not reused); if the output is byte-for-byte the same "
                f"(a refactor), run `python -m ved_data.stages.fingerprint --update --stage {name} --unchanged`")
        else:
            problems[name] = (f"stage {name!r}: its code changed{where} and its version went "
                              f"{recorded.get('version')} -> {now.version}; record it with "
                              f"`python -m ved_data.stages.fingerprint --update --stage {name} --bump`")
    for name in sorted(set(record) - set(current)):
        problems[name] = (f"stage {name!r} is recorded but no longer exists: run "
                          f"`python -m ved_data.stages.fingerprint --update --prune`")
    return problems


def _changed_modules(recorded: dict[str, str], now: dict[str, str]) -> list[str]:
    return sorted(path for path in set(recorded) | set(now) if recorded.get(path) != now.get(path))


def bump_version_in_source(stage: StageCode, package_root: Path = PACKAGE_ROOT) -> int:
    """Rewrite the stage class's `version = N` to N + 1 (adds the line when the class has none)."""
    path = _module_file(stage.module, package_root)
    assert path is not None
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    class_def = _class_def(_parse(path), stage.class_name, path)
    statement = _version_statement(class_def)
    new_version = stage.version + 1
    if statement is not None:
        index = statement.lineno - 1
        lines[index], count = re.subn(r"(version\s*(?::\s*[\w\[\]]+\s*)?=\s*)\d+", rf"\g<1>{new_version}", lines[index], count=1)
        if count != 1:
            raise FingerprintError(f"{path}:{statement.lineno}: cannot rewrite the version line")
    else:
        name_statement = next(s for s in class_def.body if isinstance(s, ast.Assign)
                              and any(isinstance(t, ast.Name) and t.id == "name" for t in s.targets))
        indent = re.match(r"\s*", lines[name_statement.lineno - 1]).group(0)
        lines.insert(name_statement.end_lineno, f"{indent}version = {new_version}\n")
    path.write_text("".join(lines), encoding="utf-8")
    return new_version


def update(stage_names: list[str], decision: str, package_root: Path = PACKAGE_ROOT,
           record_path: Path = RECORD_PATH, prune: bool = False) -> list[str]:
    """Record the current code of `stage_names` after a decision ("bump" or "unchanged"); returns what was done.

    "bump" raises the stage's `version` by one in its source unless it is already above the recorded one
    (someone bumped it by hand); a stage whose code and version already match the record is left alone.
    So running it twice, or after a merge that brought a bump, never bumps twice. (To bump a stage whose
    code did not change, e.g. for a new third-party release, edit `version` by hand, then run --bump.)
    """
    record = read_record(record_path)
    stages = {stage.name: stage for stage in discover_stages(package_root)}
    unknown = [name for name in stage_names if name not in stages]
    if unknown:
        raise FingerprintError(f"unknown stage(s) {', '.join(unknown)}; stages are {', '.join(stages)}")
    done = []
    for name in stage_names:
        stage = stages[name]
        recorded_version = record.get(name, {}).get("version")
        already = record.get(name, {}).get("fingerprint") == stage_fingerprint(stage, package_root).fingerprint
        if already and recorded_version == stage.version:
            done.append(f"{name}: already recorded (version {stage.version}); nothing to do")
            continue
        if decision == "bump":
            if recorded_version is not None and stage.version > recorded_version:
                done.append(f"{name}: version {stage.version} (already above the recorded {recorded_version})")
            else:
                new_version = bump_version_in_source(stage, package_root)
                done.append(f"{name}: version {stage.version} -> {new_version} in {stage.module}")
                stage = StageCode(stage.name, stage.module, stage.class_name, new_version)
        elif decision == "unchanged":
            if recorded_version is not None and stage.version != recorded_version:
                raise FingerprintError(
                    f"stage {name!r}: version is {stage.version} but the record says {recorded_version}; "
                    f"a changed version means a changed output: use --bump")
            done.append(f"{name}: code recorded as not changing the output (version {stage.version})")
        else:
            raise ValueError(decision)
        record[name] = stage_fingerprint(stage, package_root).as_record()
    if prune:
        for name in sorted(set(record) - set(stages)):
            del record[name]
            done.append(f"{name}: removed from the record (no such stage)")
    write_record(record, record_path)
    return done


# ----------------------------------------------------------------------------------- command line

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m ved_data.stages.fingerprint",
        description="Check (default) or refresh the recorded code fingerprints of the pipeline's stages.")
    parser.add_argument("--update", action="store_true", help="record the current code of --stage")
    parser.add_argument("--stage", action="append", default=[], help="stage to record (repeatable; 'all' = every stage whose code does not match the record)")
    decision = parser.add_mutually_exclusive_group()
    decision.add_argument("--bump", action="store_true", help="the output changed: bump `version`, then record")
    decision.add_argument("--unchanged", action="store_true", help="the output is unchanged: record the code only")
    parser.add_argument("--prune", action="store_true", help="with --update: drop records of stages that no longer exist")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        if args.update:
            if not args.stage and not args.prune:
                parser.error("--update needs --stage NAME (or --prune)")
            if args.stage and not (args.bump or args.unchanged):
                parser.error("--update --stage needs a decision: --bump (output changed) or --unchanged")
            names = args.stage
            if "all" in names:  # every stage whose code does not match the record
                names = [n for n in stale_stages(current_fingerprints(), read_record()) if n in
                         {s.name for s in discover_stages()}]
            for line in update(names, "bump" if args.bump else "unchanged", prune=args.prune):
                logger.info("%s", line)
            logger.info("recorded in %s", RECORD_PATH.name)
            return 0
        problems = stale_stages(current_fingerprints(), read_record())
    except FingerprintError as error:
        logger.error("error: %s", error)
        return 2
    for message in problems.values():
        logger.error("%s", message)
    if not problems:
        logger.info("every stage's code matches %s", RECORD_PATH.name)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
