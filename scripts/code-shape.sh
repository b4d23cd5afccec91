#!/usr/bin/env bash
# The code's shape, checked: no source file over 600 lines and no function over 150 lines outside
# tests (a file's `#[cfg(test)]` tail, tests/ folders and *tests.rs files are left out), and no
# import circle between files (scripts/import-circles.sh). Prints what breaks a rule; exit 1 if any.
#   scripts/code-shape.sh [DIR...]    default: controller bridge plant-emulator
set -euo pipefail
cd "$(dirname "$0")/.."
dirs=("$@"); [ ${#dirs[@]} -gt 0 ] || dirs=(controller bridge plant-emulator)
python3 - "${dirs[@]}" <<'PY'
import os, re, sys

MAX_FILE, MAX_FN = 600, 150

def blank(text):
    return re.sub(r"[^\n]", " ", text)

def strip(src):
    """Comments, strings and char literals blanked (newlines kept): braces in them do not count."""
    token = re.compile(r'//[^\n]*|/\*.*?\*/|r(#*)".*?"\1|b?"(?:\\.|[^"\\])*"|b?\'(?:\\.|[^\'\\])\'', re.S)
    return token.sub(lambda m: blank(m.group(0)), src)

def without_tests(code):
    cut = code.find("#[cfg(test)]")
    return code if cut < 0 else code[:cut]

def long_functions(code):
    for m in re.finditer(r"\bfn\s+(\w+)[^;{]*\{", code):
        depth, i = 0, m.end() - 1
        while i < len(code):
            depth += {"{": 1, "}": -1}.get(code[i], 0)
            if depth == 0:
                break
            i += 1
        lines = code[m.start():i].count("\n") + 1
        if lines > MAX_FN:
            yield m.group(1), lines

faults, files = [], 0
for root in sys.argv[1:]:
    for folder, subfolders, names in os.walk(root):
        subfolders[:] = [d for d in subfolders if d not in ("target", "tests")]
        for name in sorted(names):
            if not name.endswith(".rs") or name.endswith("tests.rs"):
                continue
            path = os.path.join(folder, name)
            files += 1
            code = without_tests(strip(open(path, encoding="utf-8").read()))
            length = code.count("\n")
            if length > MAX_FILE:
                faults.append(f"{path}: {length} lines outside tests (at most {MAX_FILE})")
            for fn, lines in long_functions(code):
                faults.append(f"{path}: fn {fn} is {lines} lines (at most {MAX_FN})")
for fault in faults:
    print(fault)
print(f"code-shape: {len(faults)} file(s) or function(s) too long among {files} files in {' '.join(sys.argv[1:])}")
sys.exit(1 if faults else 0)
PY
scripts/import-circles.sh "${dirs[@]}"
