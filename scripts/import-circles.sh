#!/usr/bin/env bash
# File-level import circles: a file A that refers to an item of file B (a `crate::` or `super::`
# path, in a `use` or in code) while B, directly or through other files, refers back to A. Each
# crate's files are found from its roots (src/lib.rs, src/main.rs, src/bin/*.rs) by their `mod`
# declarations; a path resolves to the deepest file module it names. A parent's plain `child::`
# paths are not counted (a module may use what it declares); its `crate::`/`super::` ones are.
#
#   scripts/import-circles.sh [DIR...]    default: controller bridge plant-emulator
#
# Test code (#[cfg(test)] items) is left out: a test may use anything of its crate.
# Prints each circle with the paths that make it; exit status 1 if there is one, 0 if none.
set -euo pipefail
cd "$(dirname "$0")/.."
exec python3 - "$@" <<'PY'
import os, re, sys

dirs = sys.argv[1:] or ["controller", "bridge", "plant-emulator"]

def strip(src):
    """Comments, strings and char literals blanked (newlines kept), so that only code is matched."""
    out, i, n = [], 0, len(src)
    blank = lambda s: re.sub(r"[^\n]", " ", s)
    while i < n:
        if src.startswith("//", i):
            j = src.find("\n", i)
            j = n if j < 0 else j
        elif src.startswith("/*", i):
            depth, j = 0, i
            while j < n:
                if src.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif src.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                    if depth == 0:
                        break
                else:
                    j += 1
        elif (m := re.match(r'b?r(#*)"', src[i:i + 12])) and (i == 0 or not (src[i - 1].isalnum() or src[i - 1] == "_")):
            end = src.find('"' + m.group(1), i + len(m.group(0)))
            j = n if end < 0 else end + 1 + len(m.group(1))
        elif src[i] == '"':
            j = i + 1
            while j < n and src[j] != '"':
                j += 2 if src[j] == "\\" else 1
            j += 1
        elif src[i] == "'" and (m := re.match(r"'(\\u\{[0-9a-fA-F]+\}|\\x[0-9a-fA-F]{2}|\\.|[^\\'])'", src[i:])):
            j = i + len(m.group(0))
        else:
            out.append(src[i])
            i += 1
            continue
        out.append(blank(src[i:j]))
        i = j
    return "".join(out)

def without_tests(code):
    """Items under #[cfg(test)] blanked: a test may use anything of its crate."""
    out = list(code)
    for m in re.finditer(r"#\[cfg\(test\)\]", code):
        depth, i = 0, m.end()
        while i < len(code):
            if code[i] == "{":
                depth += 1
            elif code[i] == "}":
                depth -= 1
                if depth == 0:
                    break
            elif code[i] == ";" and depth == 0:
                break
            i += 1
        for k in range(m.start(), min(i + 1, len(code))):
            if out[k] != "\n":
                out[k] = " "
    return "".join(out)

def use_paths(tree):
    """`a::{b, c::{d, self}}` → ["a::b", "a::c::d", "a::c"]."""
    tree = re.sub(r"\s+", "", re.sub(r"\s+as\s+\w+", "", tree))
    def expand(prefix, t):
        parts, depth, cur = [], 0, ""
        for ch in t:
            if ch == "," and depth == 0:
                parts.append(cur); cur = ""; continue
            depth += ch == "{"
            depth -= ch == "}"
            cur += ch
        parts.append(cur)
        paths = []
        for p in filter(None, parts):
            if "{" in p:
                head, rest = p.split("{", 1)
                paths += expand(prefix + head, rest[:-1])
            else:
                p = "" if p == "self" else p
                paths.append((prefix + p).rstrip(":"))
        return paths
    return expand("", tree)

class Module:
    """A file module: its file, its path from the crate root, the root file."""
    def __init__(self, path, segs, root):
        self.path, self.segs, self.root = path, segs, root

modules = {}   # (root file, module segments) → file path
files = {}     # file path → Module

def child_file(parent_file, parent_is_dir_owner, name):
    base = os.path.dirname(parent_file) if parent_is_dir_owner else os.path.splitext(parent_file)[0]
    for cand in (os.path.join(base, name + ".rs"), os.path.join(base, name, "mod.rs")):
        if os.path.exists(cand):
            return cand
    return None

def walk(file, segs, root):
    if file in files:
        return
    files[file] = Module(file, segs, root)
    modules[(root, tuple(segs))] = file
    code = strip(open(file, encoding="utf-8").read())
    owner = os.path.basename(file) in ("mod.rs", "lib.rs", "main.rs") or file == root
    for m in re.finditer(r"\bmod\s+(\w+)\s*;", code):
        child = child_file(file, owner, m.group(1))
        if child:
            walk(child, segs + [m.group(1)], root)

for d in dirs:
    for top, subdirs, names in os.walk(d):
        subdirs[:] = [s for s in subdirs if s not in ("target", ".git")]
        if os.path.basename(top) != "src":
            continue
        roots = [os.path.join(top, r) for r in ("lib.rs", "main.rs") if os.path.exists(os.path.join(top, r))]
        bins = os.path.join(top, "bin")
        if os.path.isdir(bins):
            roots += [os.path.join(bins, f) for f in sorted(os.listdir(bins)) if f.endswith(".rs")]
        for r in roots:
            walk(r, [], r)

def inline_depths(code):
    """For each offset, how many inline `mod name { … }` blocks enclose it."""
    depth_at, stack, depth, inline = [0] * (len(code) + 1), [], 0, 0
    pending = [m.end() - 1 for m in re.finditer(r"\bmod\s+\w+\s*\{", code)]
    pending_set = set(pending)
    for i, ch in enumerate(code):
        if ch == "{":
            stack.append(i in pending_set)
            inline += i in pending_set
        elif ch == "}" and stack:
            inline -= stack.pop()
        depth_at[i] = inline
    return depth_at

def resolve(mod, path, inline):
    """The file an absolute or relative (`super::`) path's item lives in."""
    segs = path.split("::")
    if segs[0] == "crate":
        at, rest = [], segs[1:]
    else:
        supers = 0
        while segs and segs[0] == "super":
            supers, segs = supers + 1, segs[1:]
        # Inside an inline module the first `super` is the file itself.
        up = max(supers - inline, 0)
        if up > len(mod.segs):
            return None
        at, rest = list(mod.segs[:len(mod.segs) - up]), segs
    for s in rest:
        if (mod.root, tuple(at + [s])) in modules:
            at.append(s)
        else:
            break
    return modules.get((mod.root, tuple(at)))

edges = {}   # (from, to) → [paths]
for file, mod in files.items():
    code = without_tests(strip(open(file, encoding="utf-8").read()))
    depth = inline_depths(code)
    refs = []
    uses = []
    for m in re.finditer(r"\buse\s+([^;]+);", code):
        uses.append((m.start(), m.end()))
        for p in use_paths(m.group(1)):
            if re.match(r"(crate|super)(::|$)", p):
                refs.append((m.start(), p))
    for m in re.finditer(r"(?<![\w$])(?:crate|super)(?:::\w+)+", code):
        if not any(a <= m.start() < b for a, b in uses):
            refs.append((m.start(), m.group(0)))
    for at, p in refs:
        target = resolve(mod, p, depth[at])
        if target and target != file:
            edges.setdefault((file, target), []).append(p)

graph = {}
for a, b in edges:
    graph.setdefault(a, set()).add(b)

# Tarjan's strongly connected components: each with more than one file is a circle.
index, low, on, stack, comps, counter = {}, {}, set(), [], [], [0]
sys.setrecursionlimit(10000)
def strong(v):
    index[v] = low[v] = counter[0]; counter[0] += 1
    stack.append(v); on.add(v)
    for w in graph.get(v, ()):
        if w not in index:
            strong(w); low[v] = min(low[v], low[w])
        elif w in on:
            low[v] = min(low[v], index[w])
    if low[v] == index[v]:
        comp = []
        while True:
            w = stack.pop(); on.discard(w); comp.append(w)
            if w == v:
                break
        if len(comp) > 1:
            comps.append(sorted(comp))
for v in sorted(files):
    if v not in index:
        strong(v)

for comp in sorted(comps):
    print("circle: " + " <-> ".join(comp))
    for a in comp:
        for b in comp:
            if (a, b) in edges:
                shown = sorted(set(edges[(a, b)]))
                print(f"  {a} -> {b}: {', '.join(shown[:4])}{' …' if len(shown) > 4 else ''}")
print(f"{len(comps)} import circle(s) among {len(files)} files in {', '.join(dirs)}")
sys.exit(1 if comps else 0)
PY
