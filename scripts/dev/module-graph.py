#!/usr/bin/env python3
"""File sizes and file-level import cycles of the workspace's crates.

Usage: python3 scripts/dev/module-graph.py [--with-tests] [crate-dir ...]
       (default: every crates/*/ with a src/, and the root package)

For each crate (its src/ directory) the module tree is followed from the crate roots (lib.rs,
main.rs, bin/*.rs) through `mod name;` declarations, `#[path = ".."]` and inline
`mod name { .. }` blocks included. Each file's code, with comments and string and char literals
blanked out, is read for the paths that name modules of the same crate: `use crate::..`,
`use super::..`, `use self::..`, relative `use child::..`, and the same paths written in code
(`crate::x::f()`, `super::X`, `child::f()`, or a name brought in by `use` followed by `::`).
Each path becomes an edge to the file of the module it names; a name that module only
re-exports (`pub use`) is followed to the file that defines it, so reaching an item through a
re-export is an edge to where it lives, not to the file that re-exports it.

A `mod child;` declaration is not an edge: a parent and its child depend on each other only
through paths, so they form a cycle only when both directions really happen (the parent uses
the child's items and the child uses the parent's). A `pub use` that the file's own code never
names is a re-export, not a use: it is no edge of its own.

Code under `#[cfg(test)] mod ..` (inline or in its own file) is left out unless --with-tests is
given: nothing but tests can import a test module, so a test that checks one file against
another (`use crate::a::X` in b.rs's tests while a.rs uses b.rs) closes no loop in the code that
ships. With --with-tests its paths count as its file's.

Printed per crate: every file's line count (largest first), with hand-written files over 1000
lines flagged as errors (a file whose first lines say "generated" or "do not edit" is allowed),
then every import cycle (strongly connected component of more than one file) with the edges
inside it and where they are written. Exit status: 1 when any crate has a cycle or an oversized
hand-written file, 2 on bad usage, 0 otherwise.

Python 3 standard library only.
"""

import os
import re
import sys

MAX_LINES = 1000
# How many of a file's first lines may say that it is generated.
GENERATED_HEAD = 5
GENERATED = re.compile(r"\bgenerated\b|do not edit", re.IGNORECASE)

IDENT = r"(?:r#)?[A-Za-z_][A-Za-z0-9_]*"
# Items whose name a module defines (what a path may name besides its child modules).
DEFINES = re.compile(
    r"\b(?:fn|struct|enum|union|trait|type|const|static|macro_rules\s*!)\s+(" + IDENT + ")"
)
MOD_DECL = re.compile(r"\bmod\s+(" + IDENT + r")\s*([;{])")
BRACE = re.compile(r"[{}]")
VISIBILITY_IN = re.compile(r"\bpub\s*\(\s*in\s+[^)]*\)")
# A `use` statement: its visibility (group 1, empty when private) and its tree (group 2).
USE_STMT = re.compile(r"(\bpub\b\s*(?:\([^)]*\))?\s*)?\buse\s+([^;]*);")
# A path of two or more segments, not itself the tail of a longer path.
PATH_IN_CODE = re.compile(
    r"(?<![\w:$])(\$crate|" + IDENT + r")((?:\s*::\s*" + IDENT + r")+)"
)
PATH_ATTR = re.compile(r"#\s*\[\s*path\s*=\s*\"([^\"]*)\"\s*\]")
# `#[cfg(test)]` right before a `mod` (other attributes and `pub` between allowed).
CFG_TEST_BEFORE_MOD = re.compile(
    r"#\s*\[\s*cfg\s*\(\s*test\s*\)\s*\]\s*(?:#\s*\[[^\]]*\]\s*)*(?:pub(?:\s*\([^)]*\))?\s*)?$"
)
# A `#[path]` attribute right before a `mod` (other attributes and `pub` between allowed).
PATH_BEFORE_MOD = re.compile(
    r"#\s*\[\s*path\s*=\s*\"([^\"]*)\"\s*\]\s*(?:#\s*\[[^\]]*\]\s*)*(?:pub(?:\s*\([^)]*\))?\s*)?$"
)


def blank(s):
    """`s` with everything but newlines turned into spaces (keeps offsets and line numbers)."""
    return re.sub(r"[^\n]", " ", s)


def ident_before(text, i):
    return i > 0 and (text[i - 1].isalnum() or text[i - 1] == "_")


CHAR_LITERAL = re.compile(r"(?:\\u\{[0-9a-fA-F_]{1,6}\}|\\x[0-9a-fA-F]{2}|\\.|[^\\'\n])'")
RAW_STRING = re.compile(r"(?:br|cr|r)(#*)\"")


def strip_code(text, keep_path_attrs=False):
    """The code of `text`: comments (nested block comments too), string literals (plain, byte,
    C and raw) and char literals blanked out, lifetimes and labels kept. With
    `keep_path_attrs`, the string of a `#[path = ".."]` attribute is kept."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        two = text[i:i + 2]
        if two == "//":
            j = text.find("\n", i)
            j = n if j < 0 else j
            out.append(blank(text[i:j]))
            i = j
        elif two == "/*":
            depth, j = 1, i + 2
            while j < n and depth:
                if text.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif text.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            out.append(blank(text[i:j]))
            i = j
        elif c in "bcr" and not ident_before(text, i) and RAW_STRING.match(text, i):
            m = RAW_STRING.match(text, i)
            close = '"' + m.group(1)
            j = text.find(close, m.end())
            j = n if j < 0 else j + len(close)
            out.append(blank(text[i:j]))
            i = j
        elif c == '"' or (c in "bc" and text[i + 1:i + 2] == '"' and not ident_before(text, i)):
            j = i + (1 if c == '"' else 2)
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            j = min(j + 1, n)
            literal = text[i:j]
            if keep_path_attrs and PATH_ATTR.search(text[max(0, i - 40):j + 1]):
                out.append(literal)
            else:
                out.append(blank(literal))
            i = j
        elif c == "'" or (c == "b" and text[i + 1:i + 2] == "'" and not ident_before(text, i)):
            start = i + (1 if c == "'" else 2)
            m = CHAR_LITERAL.match(text, start)
            if m:
                out.append(blank(text[i:m.end()]))
                i = m.end()
            else:  # a lifetime or a label
                out.append(c)
                i += 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def plain(name):
    return name[2:] if name.startswith("r#") else name


class Module:
    """A module: its path from the crate root, the file it is written in, and the names it
    defines and imports."""

    def __init__(self, path, file, child_dir):
        self.path = path  # tuple of names, () for the crate root
        self.file = file
        self.child_dir = child_dir  # where its `mod x;` finds x.rs or x/mod.rs
        self.children = {}
        self.defines = set()
        self.imports = {}  # name -> path as written in the `use`
        self.globs = []  # paths as written of `use x::*`
        self.test = False  # under `#[cfg(test)]`


class Crate:
    def __init__(self, src):
        self.src = src
        self.code = {}  # file -> code (stripped text)
        self.spans = {}  # file -> [(start, end, Module)], innermost found by the latest start
        self.file_module = {}  # file -> its outermost Module (first tree that reached it)
        self.edges = {}  # (from file, to file) -> [(line, path as written)]

    def load(self, file):
        if file not in self.code:
            with open(file, encoding="utf-8", errors="replace") as f:
                self.code[file] = strip_code(f.read(), keep_path_attrs=True)
        return self.code[file]

    def module_at(self, file, pos):
        best = None
        for start, end, module in self.spans[file]:
            if start <= pos < end and (best is None or start >= best[0]):
                best = (start, module)
        return best[1]


def crate_roots(src):
    roots = [os.path.join(src, f) for f in ("lib.rs", "main.rs")]
    bin_dir = os.path.join(src, "bin")
    if os.path.isdir(bin_dir):
        for entry in sorted(os.listdir(bin_dir)):
            p = os.path.join(bin_dir, entry)
            if entry.endswith(".rs") and os.path.isfile(p):
                roots.append(p)
            elif os.path.isfile(os.path.join(p, "main.rs")):
                roots.append(os.path.join(p, "main.rs"))
    return [r for r in roots if os.path.isfile(r)]


def child_dir_of(file):
    if os.path.basename(file) in ("mod.rs", "lib.rs", "main.rs"):
        return os.path.dirname(file)
    return file[:-3]


def build_tree(crate, root_file):
    """The module tree of one crate root; each file is read once per tree."""
    root = Module((), root_file, os.path.dirname(root_file))
    todo = [root]
    while todo:
        scan_file(crate, todo.pop(), todo)
    return root


def scan_file(crate, file_module, todo):
    """Declares the modules written in `file_module`'s file: inline ones (with the span of
    their braces) and `mod x;` ones (queued for their own files)."""
    file = file_module.file
    code = crate.load(file)
    crate.file_module.setdefault(file, file_module)
    spans = [(0, len(code) + 1, file_module)]
    # The scopes open at a point: (module, brace depth inside it, start).
    scopes = [(file_module, 0, 0)]
    depth = 0
    pending = None
    tokens = sorted(
        [(m.start(), "mod", m) for m in MOD_DECL.finditer(code)]
        + [(m.start(), m.group(), m) for m in BRACE.finditer(code)],
        key=lambda t: t[0],
    )
    for pos, kind, m in tokens:
        if kind == "mod":
            parent = scopes[-1][0]
            name = plain(m.group(1))
            test = parent.test or CFG_TEST_BEFORE_MOD.search(code, max(0, pos - 300), pos) is not None
            if m.group(2) == "{":
                child = Module(parent.path + (name,), file, os.path.join(parent.child_dir, name))
                child.test = test
                parent.children[name] = child
                pending = child
                continue
            attr = PATH_BEFORE_MOD.search(code, max(0, pos - 300), pos)
            if attr:
                base = os.path.dirname(file) if scopes[-1][0] is file_module else parent.child_dir
                candidates = [os.path.normpath(os.path.join(base, attr.group(1)))]
            else:
                candidates = [os.path.join(parent.child_dir, name + ".rs"),
                              os.path.join(parent.child_dir, name, "mod.rs")]
            found = next((c for c in candidates if os.path.isfile(c)), None)
            if found is None:
                continue
            child = Module(parent.path + (name,), found, child_dir_of(found))
            child.test = test
            parent.children[name] = child
            todo.append(child)
        elif kind == "{":
            depth += 1
            if pending is not None:
                scopes.append((pending, depth, pos))
                pending = None
        else:
            if len(scopes) > 1 and scopes[-1][1] == depth:
                module, _, start = scopes.pop()
                spans.append((start, pos, module))
            depth -= 1
    crate.spans[file] = spans


def parse_use(tree):
    """The leaves of a use tree: `a::{b, c::{self, d as e}, f::*}` gives
    [(["a", "b"], None), (["a", "c", "self"], None), (["a", "c", "d"], "e"), (["a", "f"], "*")]."""
    tree = re.sub(r"\s+as\s+", " as ", tree.strip())
    tree = re.sub(r"\s*(::|[{},])\s*", r"\1", tree)
    leaves = []

    def walk(prefix, s):
        parts, depth, start = [], 0, 0
        for k, ch in enumerate(s):
            depth += {"{": 1, "}": -1}.get(ch, 0)
            if ch == "," and depth == 0:
                parts.append(s[start:k])
                start = k + 1
        parts.append(s[start:])
        for part in (p.strip() for p in parts):
            if not part:
                continue
            brace = part.find("{")
            if brace >= 0:
                head = [plain(x) for x in part[:brace].split("::") if x]
                walk(prefix + head, part[brace + 1:part.rfind("}")])
                continue
            alias = None
            if " as " in part:
                part, alias = part.split(" as ", 1)
                alias = plain(alias.strip())
            segs = [plain(x) for x in part.split("::") if x]
            if segs and segs[-1] == "*":
                leaves.append((prefix + segs[:-1], "*"))
            else:
                leaves.append((prefix + segs, alias))

    if tree.startswith("::"):  # an extern crate path
        return []
    walk([], tree)
    return leaves


class Resolver:
    """Paths as written in a module, made absolute (from the crate root) and mapped to the file
    of what they name."""

    def __init__(self, root):
        self.root = root
        self.modules = {}
        todo = [root]
        while todo:
            m = todo.pop()
            self.modules[m.path] = m
            todo.extend(m.children.values())
        self.resolving = set()
        self.resolved = {}

    def import_target(self, module, name):
        key = (module.path, name)
        if key in self.resolved:
            return self.resolved[key]
        if key in self.resolving:
            return None
        self.resolving.add(key)
        target = self.absolute(module, module.imports[name], skip_import=name)
        self.resolving.discard(key)
        self.resolved[key] = target
        return target

    def absolute(self, module, segs, skip_import=None, via_globs=True):
        """The absolute path of `segs` written in `module`; None for anything outside the
        crate (another crate, std, a local name)."""
        segs = list(segs)
        if not segs:
            return None
        first = segs[0]
        if first in ("crate", "$crate"):
            return tuple(segs[1:])
        if first in ("self", "super"):
            base = list(module.path)
            if first == "self":
                segs = segs[1:]
            while segs and segs[0] == "super":
                if not base:
                    return None
                base.pop()
                segs = segs[1:]
            return tuple(base + segs)
        if first in module.children:
            return module.path + tuple(segs)
        if first in module.imports and first != skip_import:
            target = self.import_target(module, first)
            return None if target is None else target + tuple(segs[1:])
        for glob in module.globs if via_globs else ():
            g = self.absolute(module, glob, via_globs=False)
            gm = self.modules.get(g) if g is not None else None
            if gm is not None and gm is not module and first in gm.children:
                return gm.path + tuple(segs)
        return None

    def file_of(self, path, hops=0):
        """The file of the deepest module on `path`; when the next name is not defined there but
        imported (a re-export), the file the import leads to."""
        module = self.root
        rest = list(path)
        while rest and rest[0] in module.children:
            module = module.children[rest.pop(0)]
        if rest and hops < 16:
            name = rest[0]
            if name not in module.defines and name in module.imports:
                target = self.import_target(module, name)
                if target is not None and target != tuple(path):
                    return self.file_of(target + tuple(rest[1:]), hops + 1)
        return module.file


def mentioned(code, name):
    """Whether `code` names `name` on its own (not as a field, a method or another path's tail)."""
    return re.search(r"(?<![\w.:])" + re.escape(name) + r"(?!\w)", code) is not None


def analyse(crate, with_tests):
    for root_file in crate_roots(crate.src):
        root = build_tree(crate, root_file)
        resolver = Resolver(root)
        files = sorted({m.file for m in resolver.modules.values()})
        # What every module defines and imports.
        for file in files:
            code = crate.code[file]
            for m in DEFINES.finditer(code):
                crate.module_at(file, m.start()).defines.add(plain(m.group(1)))
            for m in USE_STMT.finditer(code):
                owner = crate.module_at(file, m.start())
                for segs, alias in parse_use(m.group(2)):
                    if alias == "*":
                        owner.globs.append(segs)
                        continue
                    if segs and segs[-1] == "self":
                        segs = segs[:-1]
                    name = alias or (segs[-1] if segs else None)
                    if name and name != "_":
                        owner.imports[name] = segs
        # Every path to crate code: in `use` statements, then in code.
        for file in files:
            code = crate.code[file]

            def add(pos, path, shown):
                if crate.module_at(file, pos).test and not with_tests:
                    return
                target = resolver.file_of(path)
                if target != file:
                    line = code.count("\n", 0, pos) + 1
                    crate.edges.setdefault((file, target), []).append((line, shown))

            uses = list(USE_STMT.finditer(code))
            outside_uses = code
            for m in uses:
                outside_uses = outside_uses[:m.start()] + blank(m.group()) + outside_uses[m.end():]
            for m in uses:
                owner = crate.module_at(file, m.start())
                for segs, alias in parse_use(m.group(2)):
                    if segs and segs[-1] == "self":
                        segs = segs[:-1]
                    if m.group(1) and (alias == "*" or not mentioned(outside_uses, alias or segs[-1])):
                        # A re-export the file's own code never names: not a use of it (whoever
                        # names it through this file gets the edge to where it is defined).
                        continue
                    path = resolver.absolute(owner, segs)
                    if path is not None:
                        add(m.start(), path, "use " + "::".join(segs + (["*"] if alias == "*" else [])))
            ranges = [(m.start(), m.end()) for m in uses]
            # `pub(in crate::a)` names where an item is visible, not something it uses.
            ranges += [(m.start(), m.end()) for m in VISIBILITY_IN.finditer(code)]
            for m in PATH_IN_CODE.finditer(code):
                if any(s <= m.start() < e for s, e in ranges):
                    continue
                segs = [plain(m.group(1))] + [plain(s.strip()) for s in m.group(2).split("::") if s.strip()]
                path = resolver.absolute(crate.module_at(file, m.start()), segs)
                if path is not None:
                    add(m.start(), path, "::".join(segs))


def cycles(nodes, edges):
    """Strongly connected components of more than one node (Tarjan, iterative)."""
    adj = {n: [] for n in nodes}
    for a, b in edges:
        if a in adj and b in adj:
            adj[a].append(b)
    for n in adj:
        adj[n].sort()
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = 0
    for start in sorted(nodes):
        if start in index:
            continue
        work = [(start, 0)]
        while work:
            v, k = work.pop()
            if k == 0:
                index[v] = low[v] = counter
                counter += 1
                stack.append(v)
                on_stack.add(v)
            if k < len(adj[v]):
                work.append((v, k + 1))
                w = adj[v][k]
                if w not in index:
                    work.append((w, 0))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[v])
    return out


def is_generated(file):
    with open(file, encoding="utf-8", errors="replace") as f:
        head = [next(f, "") for _ in range(GENERATED_HEAD)]
    return any(GENERATED.search(line) for line in head)


def report(crate_dir, repo_root, with_tests):
    """Prints one crate's report; returns whether it found an error (None: no such crate)."""
    src = os.path.join(crate_dir, "src")
    if not os.path.isdir(src):
        print(f"{crate_dir}: no src/ directory", file=sys.stderr)
        return None
    crate = Crate(src)
    analyse(crate, with_tests)

    def rel(p):
        return os.path.relpath(p, src)

    failed = False
    print(f"== {os.path.relpath(os.path.join(crate_dir, 'src'), repo_root)}")
    sizes = []
    for dirpath, dirs, names in os.walk(src):
        dirs.sort()
        for name in names:
            if name.endswith(".rs"):
                f = os.path.join(dirpath, name)
                with open(f, encoding="utf-8", errors="replace") as h:
                    sizes.append((sum(1 for _ in h), f))
    sizes.sort(key=lambda s: (-s[0], s[1]))
    for lines, f in sizes:
        note = ""
        if lines > MAX_LINES:
            if is_generated(f):
                note = "  (generated)"
            else:
                note = f"  ERROR: hand-written and over {MAX_LINES} lines"
                failed = True
        if f not in crate.file_module:
            note += "  (in no module tree)"
        print(f"  {lines:6}  {rel(f)}{note}")
    found = cycles(set(crate.file_module), crate.edges)
    for comp in found:
        failed = True
        members = set(comp)
        print(f"  ERROR: import cycle among {len(comp)} files: " + ", ".join(rel(f) for f in comp))
        for (a, b), where in sorted(crate.edges.items()):
            if a in members and b in members:
                shown = "; ".join(f"{line}: {text}" for line, text in where[:3])
                more = f"; +{len(where) - 3} more" if len(where) > 3 else ""
                print(f"      {rel(a)} -> {rel(b)}  ({shown}{more})")
    if not found:
        tests = "test code included" if with_tests else "test code left out"
        print(f"  no import cycles ({len(crate.file_module)} files, {len(crate.edges)} file-to-file edges, {tests})")
    return failed


def main(argv):
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__.strip())
        return 0
    with_tests = "--with-tests" in argv
    argv = [a for a in argv if a != "--with-tests"]
    unknown = [a for a in argv if a.startswith("-")]
    if unknown:
        print(f"unknown option {unknown[0]}; usage: module-graph.py [--with-tests] [crate-dir ...]",
              file=sys.stderr)
        return 2
    repo_root = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
    if argv:
        crate_dirs = [os.path.abspath(a) for a in argv]
    else:
        crates = os.path.join(repo_root, "crates")
        crate_dirs = sorted(
            os.path.join(crates, d) for d in os.listdir(crates)
            if os.path.isdir(os.path.join(crates, d, "src"))
        )
        if os.path.isdir(os.path.join(repo_root, "src")):
            crate_dirs.append(repo_root)
    failed = False
    for d in crate_dirs:
        result = report(d, repo_root, with_tests)
        if result is None:
            return 2
        failed |= result
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
