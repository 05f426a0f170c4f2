"""Mutation harness: plant curated single bugs one at a time in a copy of the repository and run the tests.

Every `mutants/*.toml` holds `[[mutant]]` entries:

    id = "battery-r-zero"                      # unique over all files
    file = "vehicle/driveline.py"              # relative to the repository root
    old = "..."                                # exact text, occurring exactly once in `file`
    new = "..."                                # what replaces it (a plausible single bug)
    description = "..."                        # what the bug is, in words
    fast = false                               # true: part of the CI subset (`--fast`)
    tests = ["tests/test_x.py", ...]           # optional: what to run (pytest args); default the whole suite

A mutant whose `old` is missing or ambiguous, whose mutated file no longer parses, or whose tests do not exist
is refused before anything runs. Each mutant is applied to a persistent copy of the repository under
--workdir, pytest runs there with -x, and the mutant is killed when the tests fail (or cannot be collected, or
time out) and survives when they pass.

Numba's on-disk cache is keyed on the content of each kernel's own source file, not on the files it calls
into or takes constants from. The harness therefore keeps one warm pristine copy (`base`, whose baseline run
fills the cache), restores each job copy from it before every mutant (only changed files are copied back, so
the warm cache survives mutants that do not touch compiled code), and for a mutant in a Python module deletes
the cached kernels of every compiled module that imports that module, directly or not, so that no stale
compiled code can hide the bug.

Usage: python tools/mutants.py [--fast] [--only ID ...] [--jobs N] [--no-baseline] [--list] [--check]
Exit status: 0 all killed, 1 some survived, 2 refused or the harness failed (bad mutant, failing baseline).
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import json
import os
import queue
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
KEYS = {"id", "file", "old", "new", "description", "fast", "tests"}
REQUIRED = ("id", "file", "old", "new", "description", "fast")
PACKAGES = ("vehicle", "regen_env", "agents", "hardware")
SKIP_DIRS = {".git", ".venv", ".pytest_cache", ".ruff_cache", ".hypothesis", "out", "runs", "build", "dist"}


class MutantError(Exception):
    """A mutant (or the harness setup) that cannot be run as written."""


@dataclass(frozen=True)
class Mutant:
    id: str
    file: str
    old: str
    new: str
    description: str
    fast: bool
    tests: tuple[str, ...] = ()
    source: str = ""  # the mutants/*.toml it came from


@dataclass
class Result:
    id: str
    file: str
    status: str  # killed | survived | timeout | error
    seconds: float
    cpu_s: float = 0.0
    killed_by: str = ""
    description: str = ""
    output_tail: str = field(default="", repr=False)


# ------------------------------------------------------------------------------------------ loading
def load_mutants(root: Path = ROOT, pattern: str = "mutants/*.toml") -> list[Mutant]:
    """All mutants of the repository, validated against its present files (MutantError names the problem)."""
    out: list[Mutant] = []
    seen: dict[str, str] = {}
    files = sorted(root.glob(pattern))
    if not files:
        raise MutantError(f"no mutant files match {pattern!r} under {root}")
    for path in files:
        rel = path.relative_to(root).as_posix()
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as e:
            raise MutantError(f"{rel}: invalid TOML: {e}") from None
        extra = set(data) - {"mutant"}
        if extra:
            raise MutantError(f"{rel}: unknown top-level key(s) {sorted(extra)}; expected only [[mutant]] tables")
        for k, entry in enumerate(data.get("mutant", [])):
            where = f"{rel}: mutant #{k + 1} ({entry.get('id', '?')!r})"
            missing = [key for key in REQUIRED if key not in entry]
            if missing:
                raise MutantError(f"{where}: missing key(s) {missing}")
            unknown = set(entry) - KEYS
            if unknown:
                raise MutantError(f"{where}: unknown key(s) {sorted(unknown)}; expected {sorted(KEYS)}")
            for key in ("id", "file", "old", "new", "description"):
                if not isinstance(entry[key], str) or (key != "new" and not entry[key]):
                    raise MutantError(f"{where}: {key} must be a non-empty string, got {entry[key]!r}")
            if not isinstance(entry["fast"], bool):
                raise MutantError(f"{where}: fast must be true or false, got {entry['fast']!r}")
            tests = entry.get("tests", [])
            if not isinstance(tests, list) or not all(isinstance(t, str) and t for t in tests):
                raise MutantError(f"{where}: tests must be a list of pytest paths, got {tests!r}")
            m = Mutant(id=entry["id"], file=entry["file"], old=entry["old"], new=entry["new"],
                       description=entry["description"], fast=entry["fast"], tests=tuple(tests), source=rel)
            if m.id in seen:
                raise MutantError(f"{where}: id {m.id!r} already used in {seen[m.id]}")
            seen[m.id] = rel
            check_mutant(m, root)
            out.append(m)
    return out


def check_mutant(m: Mutant, root: Path) -> str:
    """The mutated text of m's file; refuses a missing or ambiguous `old` and a result that does not parse."""
    where = f"{m.source}: mutant {m.id!r}"
    target = root / m.file
    if not target.is_file():
        raise MutantError(f"{where}: file {m.file!r} does not exist")
    text = target.read_text()
    count = text.count(m.old)
    if count != 1:
        what = "does not occur" if count == 0 else f"occurs {count} times (ambiguous)"
        raise MutantError(f"{where}: old text {m.old!r} {what} in {m.file}; expected exactly once")
    if m.new == m.old:
        raise MutantError(f"{where}: new equals old, nothing is mutated")
    mutated = text.replace(m.old, m.new)
    try:
        if target.suffix == ".py":
            compile(mutated, m.file, "exec")
        elif target.suffix == ".toml":
            tomllib.loads(mutated)
    except (SyntaxError, tomllib.TOMLDecodeError) as e:
        raise MutantError(f"{where}: the mutated {m.file} does not parse ({e}); a mutant must be a plausible "
                          "bug, not a syntax error") from None
    for t in m.tests:
        p = t.split("::")[0]
        if not p.startswith("-") and not (root / p).exists():
            raise MutantError(f"{where}: test path {p!r} does not exist")
    return mutated


# ------------------------------------------------------------------------------------------ the copies
def source_files(root: Path) -> list[str]:
    """Tracked and untracked-but-not-ignored files (what a commit of the working tree would hold)."""
    try:
        r = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=root,
                           capture_output=True, check=True)
        names = [n for n in r.stdout.decode().split("\0") if n]
        return sorted(n for n in names if (root / n).is_file())
    except (OSError, subprocess.CalledProcessError):
        out = []
        for dirpath, dirs, files in os.walk(root):
            dirs[:] = [d for d in dirs if d not in SKIP_DIRS and d != "__pycache__"]
            out += [os.path.relpath(os.path.join(dirpath, f), root) for f in files]
        return sorted(out)


def cache_files(root: Path) -> list[str]:
    """Bytecode and numba cache files in the packages' and tests' __pycache__ folders."""
    out = []
    for top in (*PACKAGES, "tests"):
        for p in (root / top).rglob("__pycache__/*"):
            if p.is_file():
                out.append(p.relative_to(root).as_posix())
    return sorted(out)


def _same(a: os.stat_result, b: os.stat_result) -> bool:
    return a.st_size == b.st_size and a.st_mtime_ns == b.st_mtime_ns


def mirror(src: Path, dst: Path, names: Iterable[str], prune: Iterable[str] = ()) -> int:
    """Make dst hold exactly `names` as in src (copies only files whose size or mtime differ), and delete any
    other file under dst's `prune` folders. Returns the number of files copied."""
    names = set(names)
    copied = 0
    for n in names:
        s, d = src / n, dst / n
        try:
            if d.exists() and _same(s.stat(), d.stat()):
                continue
        except FileNotFoundError:
            continue
        d.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(s, d)
        copied += 1
    for top in prune:
        base = dst / top
        if not base.exists():
            continue
        for dirpath, _dirs, files in os.walk(base):
            for f in files:
                rel = os.path.relpath(os.path.join(dirpath, f), dst)
                if rel not in names:
                    os.unlink(os.path.join(dirpath, f))
    return copied


# ------------------------------------------------------------------------------------------ numba deps
def _module_file(root: Path, module: str) -> Path | None:
    parts = module.split(".")
    for cand in (root.joinpath(*parts).with_suffix(".py"), root.joinpath(*parts, "__init__.py")):
        if cand.is_file():
            return cand
    return None


def _module_level(tree: ast.AST) -> Iterable[ast.AST]:
    """Nodes outside function bodies: the imports that bind module globals, which compiled kernels can see
    (an import inside a Python function is invisible to numba code)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        todo += [c for c in ast.iter_child_nodes(node)
                 if not isinstance(c, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)]


def import_graph(root: Path) -> dict[Path, set[Path]]:
    """Repository module -> repository modules it imports at module level (relative or absolute)."""
    graph: dict[Path, set[Path]] = {}
    for top in PACKAGES:
        for f in (root / top).rglob("*.py"):
            if "__pycache__" in f.parts:
                continue
            pkg = f.relative_to(root).with_suffix("").parts[:-1]
            deps: set[Path] = set()
            try:
                tree = ast.parse(f.read_text())
            except SyntaxError:
                tree = ast.Module(body=[], type_ignores=[])
            for node in _module_level(tree):
                if isinstance(node, ast.Import):
                    mods = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom):
                    if node.level:
                        base = list(pkg[: len(pkg) - node.level + 1])
                        mod = ".".join(base + ([node.module] if node.module else []))
                    else:
                        mod = node.module or ""
                    mods = [mod] + [f"{mod}.{a.name}" for a in node.names]
                else:
                    continue
                for m in mods:
                    p = _module_file(root, m) if m else None
                    if p is not None and p != f:
                        deps.add(p)
            graph[f] = deps
    return graph


def compiled_dependents(root: Path, target: Path) -> list[Path]:
    """Modules with numba kernels that import `target` directly or transitively (and target itself if it has
    kernels): their cached machine code may hold target's old functions or constants."""
    graph = import_graph(root)
    closure: dict[Path, set[Path]] = {}

    def deps(f: Path) -> set[Path]:
        if f not in closure:
            closure[f] = set()
            todo = list(graph.get(f, ()))
            while todo:
                d = todo.pop()
                if d not in closure[f]:
                    closure[f].add(d)
                    todo += graph.get(d, ())
        return closure[f]

    out = []
    for f in graph:
        if (f == target or target in deps(f)) and "numba" in f.read_text():
            out.append(f)
    return sorted(out)


def drop_numba_cache(module: Path) -> int:
    """Delete the numba cache files (index and data) of a module's kernels; returns how many."""
    n = 0
    cache = module.parent / "__pycache__"
    if cache.is_dir():
        for p in cache.iterdir():
            if p.name.startswith(module.stem + ".") and p.suffix in (".nbi", ".nbc"):
                p.unlink()
                n += 1
    return n


# ------------------------------------------------------------------------------------------ running
def related_tests(root: Path, m: Mutant) -> list[str]:
    """For a mutant without `tests`: the test files that name its module (or preset) first, most mentions
    first, then every other test file: the whole suite, in an order that kills early."""
    target = Path(m.file)
    if target.suffix == ".py":
        dotted = ".".join(target.with_suffix("").parts)
        keys = [dotted, f"import {target.stem}", f"{target.stem}."]
    else:
        keys = [target.stem]
    scored = []
    for f in sorted((root / "tests").glob("test_*.py")):
        text = f.read_text()
        n = sum(text.count(k) for k in keys)
        if n:
            scored.append((-n, f.relative_to(root).as_posix()))
    first = [name for _, name in sorted(scored)]
    rest = [f.relative_to(root).as_posix() for f in sorted((root / "tests").glob("test_*.py"))]
    return first + [f for f in rest if f not in first]


# checks the mutant list against the pristine tree: in a mutated copy it always fails, which is no kill
META_TEST = "tests/test_mutation_holes.py::test_every_curated_mutant_still_applies_to_the_tree"


def pytest_cmd(tests: Iterable[str]) -> list[str]:
    return [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-W", "ignore::DeprecationWarning",
            "--deselect", META_TEST, *(tests or ["tests"])]


def _env(cwd: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(cwd)
    env.pop("PYTEST_ADDOPTS", None)
    return env


def check_imports_from(cwd: Path) -> None:
    """The copy must import its own packages, not an installed (editable) checkout."""
    code = f"import importlib.util as u; print(*(u.find_spec(p).origin for p in {PACKAGES[:2]!r}), sep=' ')"
    r = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=_env(cwd), capture_output=True, text=True)
    origins = r.stdout.split()
    if r.returncode != 0 or not origins or not all(Path(o).resolve().is_relative_to(cwd.resolve()) for o in origins):
        raise MutantError(f"the copy in {cwd} imports {origins or r.stderr.strip()}, not its own packages")


FAILED_RE = re.compile(r"^(FAILED|ERROR) (\S+)", re.MULTILINE)


def run_tests(cwd: Path, tests: Iterable[str], timeout_s: float) -> tuple[int | None, str, float, float]:
    """Run pytest in cwd: (exit code or None on timeout, output, wall s, CPU s of the pytest process tree)."""
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as log:
        p = subprocess.Popen(pytest_cmd(tests), cwd=cwd, env=_env(cwd), stdout=log, stderr=subprocess.STDOUT,
                             text=True, start_new_session=True)
        rc: int | None = None
        cpu = 0.0
        while True:  # os.wait4 gives this child's own CPU time, also when several jobs run at once
            pid, status, usage = os.wait4(p.pid, os.WNOHANG)
            if pid:
                rc, cpu = os.waitstatus_to_exitcode(status), usage.ru_utime + usage.ru_stime
                p.returncode = rc
                break
            if time.perf_counter() - t0 > timeout_s:
                os.killpg(p.pid, 9)
                _, _, usage = os.wait4(p.pid, 0)
                p.returncode, cpu = -9, usage.ru_utime + usage.ru_stime
                break
            time.sleep(0.2)
        log.seek(0)
        out = log.read()
    return rc, out, time.perf_counter() - t0, cpu


def classify(rc: int | None, out: str) -> tuple[str, str]:
    """pytest exit code -> (status, killing test). 1 failures, 2 collection errors (e.g. a preset the loader
    refuses): killed; 0: survived; None: timeout (counted as killed); 3-5 (internal error, usage, nothing
    collected): error, so that a mutant can never be 'killed' by a broken harness call."""
    if rc is None:
        return "timeout", ""
    if rc in (1, 2):
        m = FAILED_RE.search(out)
        by = m.group(2) if m else ("collection" if rc == 2 else "?")
        return "killed", by
    if rc == 0:
        return "survived", ""
    return "error", f"pytest exit code {rc}"


def apply_mutant(m: Mutant, job: Path) -> list[str]:
    """Write m into the job copy; drop stale compiled kernels. Returns the modules whose numba cache went."""
    target = job / m.file
    mutated = check_mutant(m, job)
    dropped = []
    if target.suffix == ".py":
        for mod in compiled_dependents(job, target):
            if drop_numba_cache(mod):
                dropped.append(mod.relative_to(job).as_posix())
    target.write_text(mutated)
    return dropped


class Harness:
    def __init__(self, root: Path, workdir: Path, jobs: int, timeout_s: float) -> None:
        self.root, self.workdir, self.jobs, self.timeout_s = root, workdir, max(1, jobs), timeout_s
        self.base = workdir / "base"
        self.names = source_files(root)
        self.lock = threading.Lock()

    def prepare(self) -> None:
        """Mirror the working tree and its warm caches into `base`."""
        self.base.mkdir(parents=True, exist_ok=True)
        caches = cache_files(self.root)
        mirror(self.root, self.base, self.names + caches, prune=(*PACKAGES, "tests", "mutants", "tools"))
        check_imports_from(self.base)

    def baseline(self, tests: list[str]) -> float:
        rc, out, sec, _ = run_tests(self.base, tests, self.timeout_s * 3)
        if rc != 0:
            tail = "\n".join(out.splitlines()[-30:])
            raise MutantError(f"the unmutated tests fail in {self.base} (exit {rc}); fix them first:\n{tail}")
        return sec

    def _job_dirs(self) -> queue.Queue:
        q: queue.Queue = queue.Queue()
        for k in range(self.jobs):
            q.put(self.workdir / f"job-{k}")
        return q

    def _restore(self, job: Path) -> None:
        names = self.names + cache_files(self.base)
        mirror(self.base, job, names, prune=(*PACKAGES, "tests", "mutants", "tools"))

    def run_one(self, m: Mutant, jobs: queue.Queue) -> Result:
        job = jobs.get()
        try:
            self._restore(job)
            apply_mutant(m, job)
            tests = list(m.tests) or related_tests(job, m)
            # pytest merges overlapping arguments into file order (a node id and its file), so the first entry,
            # the one that should kill the mutant, runs on its own; the rest only if it passes
            rc, out, sec, cpu = run_tests(job, tests[:1], self.timeout_s)
            if rc == 0 and len(tests) > 1:
                rc, out2, sec2, cpu2 = run_tests(job, tests[1:], max(self.timeout_s - sec, 1.0))
                out, sec, cpu = out + out2, sec + sec2, cpu + cpu2
            status, by = classify(rc, out)
            return Result(m.id, m.file, status, sec, cpu, by, m.description, "\n".join(out.splitlines()[-40:]))
        finally:
            jobs.put(job)

    def run(self, mutants: list[Mutant], report) -> list[Result]:
        jobs = self._job_dirs()
        for k in range(self.jobs):
            job = self.workdir / f"job-{k}"
            self._restore(job)
            check_imports_from(job)
        results: list[Result] = []
        with ThreadPoolExecutor(max_workers=self.jobs) as pool:
            futures = [pool.submit(self.run_one, m, jobs) for m in mutants]
            for f in futures:
                r = f.result()
                results.append(r)
                report(r, len(results), len(mutants))
        for k in range(self.jobs):  # leave the copies pristine
            self._restore(self.workdir / f"job-{k}")
        return results


# ------------------------------------------------------------------------------------------ reporting
def score(results: list[Result]) -> tuple[int, int, float]:
    counted = [r for r in results if r.status in ("killed", "timeout", "survived")]
    killed = sum(r.status in ("killed", "timeout") for r in counted)
    return killed, len(counted), (100.0 * killed / len(counted) if counted else float("nan"))


def table(results: list[Result], total_s: float, header: str = "") -> str:
    rows = ["| mutant | file | result | killed by | wall s | CPU s |", "|---|---|---|---|---:|---:|"]
    for r in results:
        rows.append(f"| `{r.id}` | {r.file} | {r.status} | {r.killed_by.replace('|', '/')} | {r.seconds:.1f} "
                    f"| {r.cpu_s:.1f} |")
    k, n, pct = score(results)
    surv = [r.id for r in results if r.status == "survived"]
    err = [r.id for r in results if r.status == "error"]
    slow = [r.id for r in results if r.status == "timeout"]
    lines = ([header, ""] if header else []) + rows + [
        "", f"Score: {k}/{n} killed ({pct:.1f} %); survived: {', '.join(surv) or 'none'}"
        + (f"; of the killed, {len(slow)} only by timeout ({', '.join(slow)})" if slow else "")
        + (f"; errors: {', '.join(err)}" if err else "")
        + f". Wall time {total_s / 60:.1f} min; CPU time of the mutant runs "
        f"{sum(r.cpu_s for r in results) / 60:.1f} min."]
    return "\n".join(lines)


def git_commit(root: Path) -> str:
    try:
        r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True).stdout.strip()
        return r.stdout.strip() + ("+dirty" if dirty else "")
    except OSError:
        return "unknown"


def default_workdir(root: Path) -> Path:
    tag = hashlib.sha1(str(root).encode()).hexdigest()[:10]
    return Path(tempfile.gettempdir()) / f"regen-mutants-{tag}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fast", action="store_true", help="only the CI subset (fast = true)")
    ap.add_argument("--only", nargs="+", metavar="ID", help="only these mutant ids")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="mutants run at once")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per mutant before it counts as killed")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the unmutated run (only when the same tests just passed on this tree, as in CI)")
    ap.add_argument("--workdir", type=Path, default=None, help="persistent copies (default: a fixed temp path)")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "mutants", help="where last.md / last.json go")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--check", action="store_true", help="validate the mutant files and exit")
    a = ap.parse_args(argv)
    try:
        mutants = load_mutants(ROOT)
    except MutantError as e:
        print(f"mutants: refused: {e}", file=sys.stderr)
        return 2
    if a.fast:
        mutants = [m for m in mutants if m.fast]
    if a.only:
        unknown = sorted(set(a.only) - {m.id for m in mutants})
        if unknown:
            print(f"mutants: unknown id(s) {unknown} (in this selection)", file=sys.stderr)
            return 2
        mutants = [m for m in mutants if m.id in set(a.only)]
    if not mutants:
        print("mutants: no mutant selected; failing", file=sys.stderr)
        return 2
    if a.list or a.check:
        for m in mutants:
            print(f"{m.id:36s} {'fast' if m.fast else '    '} {m.file:38s} {m.description}")
        print(f"{len(mutants)} mutants valid ({sum(m.fast for m in mutants)} fast)")
        return 0
    workdir = a.workdir or default_workdir(ROOT)
    h = Harness(ROOT, workdir, a.jobs, a.timeout)
    t0 = time.perf_counter()
    commit = git_commit(ROOT)
    print(f"mutants: {len(mutants)} mutants, {a.jobs} job(s), copies in {workdir}, commit {commit}", flush=True)
    try:
        h.prepare()
        if not a.no_baseline:
            tests: list[str] = []
            for m in mutants:
                for t in m.tests or ("tests",):
                    if t not in tests:
                        tests.append(t)
            if "tests" in tests:
                tests = ["tests"]
            print(f"mutants: baseline run of the unmutated tests ({len(tests)} path(s))...", flush=True)
            print(f"mutants: baseline passed in {h.baseline(tests):.0f} s", flush=True)

        def report(r: Result, k: int, n: int) -> None:
            by = f" by {r.killed_by}" if r.killed_by else ""
            print(f"[{k:>3}/{n}] {r.status:8s} {r.id}{by} ({r.seconds:.1f} s, CPU {r.cpu_s:.1f} s)", flush=True)
            if r.status in ("survived", "error"):
                print("        " + r.description, flush=True)
                if r.status == "error":
                    print(r.output_tail, flush=True)

        results = h.run(mutants, report)
    except MutantError as e:
        print(f"mutants: {e}", file=sys.stderr)
        return 2
    total = time.perf_counter() - t0
    head = (f"`python tools/mutants.py{' --fast' if a.fast else ''}` on commit `{commit}`, {a.jobs} job(s), "
            f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    text = table(results, total, head)
    print()
    print(text)
    a.out.mkdir(parents=True, exist_ok=True)
    name = "last-fast" if a.fast else "last"
    (a.out / f"{name}.md").write_text(text + "\n")
    (a.out / f"{name}.json").write_text(json.dumps({"commit": commit, "wall_s": total, "jobs": a.jobs,
                                                    "results": [asdict(r) for r in results]}, indent=1))
    if any(r.status == "error" for r in results):
        return 2
    return 1 if any(r.status == "survived" for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
