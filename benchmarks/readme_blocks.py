"""Run the README's code blocks one after another, as a new user would in a fresh clone, timing each command.

    python benchmarks/readme_blocks.py                 # in the clone's root, its virtual environment active
    python benchmarks/readme_blocks.py --with-tests    # also the test command (about 15 minutes on 2 cores)

Every line of a ``bash`` block runs in order in the README's folder (so that one block's files meet the next
block's commands, as they would for a user), and the ``python`` blocks run as one script. Skipped, and listed
as skipped: the lines that wait for a person (the teach page and terminal), the cluster example (``srun``), the
multi-process lines with placeholders (``...``) and, without ``--with-tests``, the test command. Prints a
Markdown table (command, seconds, exit status) and exits 1 at the first command that fails.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time

INTERACTIVE = ("open it", "the same in the terminal", "go on after a kill")
TEST_COMMAND = "python -m pytest"


def blocks(text: str) -> list[tuple[str, str]]:
    """``(language, body)`` of each fenced block of a Markdown text, in order (indented fences included)."""
    return [(m.group(1), re.sub(r"^ {0,4}", "", m.group(2), flags=re.M))
            for m in re.finditer(r"^ *```(\w+)\n(.*?)^ *```", text, flags=re.S | re.M)]


def commands(text: str, with_tests: bool) -> list[tuple[str, str | None]]:
    """``(command, why skipped or None)`` of every line of the bash blocks, then the python blocks as one."""
    out, python = [], []
    for language, body in blocks(text):
        if language == "python":
            python.append(body)
            continue
        if language != "bash":
            continue
        for line in body.replace("\\\n", " ").splitlines():
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            skip = ("waits for a person" if any(word in line for word in INTERACTIVE)
                    else "a cluster's" if line.startswith("srun") or "--distributed" in line
                    else "the test command (--with-tests runs it)" if TEST_COMMAND in line and not with_tests
                    else None)
            out.append((line, skip))
    if python:
        out.append(("python - <<'EOF'\n" + "\n".join(python) + "EOF", None))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--readme", default="README.md")
    parser.add_argument("--with-tests", action="store_true")
    args = parser.parse_args(argv)
    root = os.path.dirname(os.path.abspath(args.readme))
    with open(args.readme) as f:
        todo = commands(f.read(), args.with_tests)
    print("| command | seconds | exit |\n|---|---|---|")
    for command, skip in todo:
        shown = command.splitlines()[0] + (" (the README's python blocks)" if "\n" in command else "")
        if skip:
            print(f"| `{shown}` | skipped: {skip} | |", flush=True)
            continue
        start = time.perf_counter()
        done = subprocess.run(["bash", "-o", "pipefail", "-c", command], cwd=root, capture_output=True, text=True)
        print(f"| `{shown}` | {time.perf_counter() - start:.0f} | {done.returncode} |", flush=True)
        if done.returncode != 0:
            print(f"FAILED: {shown}\n{done.stdout[-2000:]}{done.stderr[-2000:]}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
