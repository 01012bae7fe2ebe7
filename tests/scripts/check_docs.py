#!/usr/bin/env python3
"""Docs that cannot rot: the checks behind the Docs.* tests (tests/CMakeLists.txt).

  check_docs.py links FILE.md...
      Every relative link and image in the files resolves to a file of the repository, and a
      '#anchor' names a heading of its target (GitHub's heading ids). External links are not
      followed (the tests run without a network).

  check_docs.py run --build DIR FILE.md
      Runs the file's runnable shell blocks: a fenced block whose opening fence follows the line
      '<!-- docs-test: run -->', or '<!-- docs-test: run VAR=value ... -->' to give that block
      environment variables (tiny sizes for a long command). The blocks run in order, each with
      'bash -euo pipefail', in one fresh folder that mirrors the repository: build/ there is DIR,
      the build under test, and every other top-level entry links to the sources. A later block
      sees what an earlier one wrote, as a reader following the page would.

A failure names the file and line of the link or block, and prints the block's output.
"""
import argparse
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import unicodedata

REPOSITORY = os.path.realpath(os.path.join(os.path.dirname(__file__), "..", ".."))
MARKER = re.compile(r"^<!--\s*docs-test:\s*run(?P<env>(\s+[A-Za-z_][A-Za-z0-9_]*=\S*)*)\s*-->\s*$")
FENCE = re.compile(r"^(?P<indent> {0,3})(?P<fence>`{3,}|~{3,})(?P<info>.*)$")
INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?(?P<target>[^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_LINK = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(?P<target>\S+?)>?(?:\s+\"[^\"]*\")?\s*$")
HTML_LINK = re.compile(r"<(?:img|a)\s[^>]*(?:src|href)=\"(?P<target>[^\"]+)\"", re.IGNORECASE)
CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1")
# A block may run this long; a page's blocks are meant to take seconds (tiny sizes).
BLOCK_TIMEOUT_S = 600


def fail(message):
    print(f"check_docs: {message}", file=sys.stderr)
    sys.exit(1)


def read_lines(path):
    try:
        with open(path, encoding="utf-8") as f:
            return f.read().split("\n")
    except OSError as e:
        fail(f"{path}: cannot be read ({e.strerror})")


def split_fences(lines):
    """Yields (line number, text, in_fence, fence_opening_info) for each line; fence lines are in."""
    fence = None
    for number, text in enumerate(lines, 1):
        match = FENCE.match(text)
        if fence is None and match:
            fence = match.group("fence")
            yield number, text, True, match.group("info").strip()
        elif fence is not None:
            if match and match.group("fence")[0] == fence[0] and len(match.group("fence")) >= len(fence) \
                    and not match.group("info").strip():
                fence = None
            yield number, text, True, None
        else:
            yield number, text, False, None


def heading_ids(path):
    """GitHub's ids of the headings of a Markdown file: lower case, punctuation dropped, spaces to
    '-', and '-1', '-2' ... after a repeated one."""
    ids, seen = set(), {}
    for _, text, in_fence, _ in split_fences(read_lines(path)):
        match = re.match(r"^ {0,3}#{1,6}\s+(.*?)\s*#*\s*$", text)
        if in_fence or not match:
            continue
        title = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", match.group(1))  # a link's text stays
        title = re.sub(r"<[^>]+>", "", title).lower()
        slug = "".join(c for c in title if c in " -_" or unicodedata.category(c)[0] in "LN")
        slug = slug.replace(" ", "-")
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        ids.add(slug if count == 0 else f"{slug}-{count}")
    return ids


def links_of(path):
    for number, text, in_fence, _ in split_fences(read_lines(path)):
        if in_fence:
            continue
        prose = CODE_SPAN.sub("", text)
        for pattern in (INLINE_LINK, REFERENCE_LINK, HTML_LINK):
            for match in pattern.finditer(prose):
                yield number, match.group("target")


def check_links(files):
    problems = []
    for path in files:
        for number, target in links_of(path):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):
                continue  # https:, mailto: ... : not followed
            place, _, anchor = target.partition("#")
            resolved = os.path.realpath(os.path.join(os.path.dirname(path), place)) if place else os.path.realpath(path)
            where = f"{path}:{number}: link '{target}'"
            if os.path.commonpath([resolved, REPOSITORY]) != REPOSITORY:
                problems.append(f"{where} leaves the repository ({resolved})")
            elif not os.path.exists(resolved):
                problems.append(f"{where}: no such file ({os.path.relpath(resolved, REPOSITORY)})")
            elif anchor:
                if not resolved.endswith(".md"):
                    problems.append(f"{where}: an anchor into a file that is not Markdown")
                elif anchor not in heading_ids(resolved):
                    problems.append(f"{where}: no heading '#{anchor}' in {os.path.relpath(resolved, REPOSITORY)}")
    for problem in problems:
        print(problem, file=sys.stderr)
    if problems:
        fail(f"{len(problems)} broken link(s) in {len(files)} file(s)")
    print(f"check_docs: every relative link and image of {len(files)} file(s) resolves")


def runnable_blocks(path):
    """(line of the opening fence, environment, text) of each runnable block, in order."""
    lines = read_lines(path)
    blocks, current = [], None
    for number, text, in_fence, info in split_fences(lines):
        before = lines[number - 2].strip() if number >= 2 else ""
        if info is not None:  # an opening fence: runnable when the line before is a marker
            marker = MARKER.match(before)
            if marker:
                if info.split()[:1] not in (["sh"], ["bash"], ["shell"]):
                    fail(f"{path}:{number}: a runnable block must be a shell block (```sh), not '{info}'")
                env = dict(item.split("=", 1) for item in shlex.split(marker.group("env")))
                current = (number, env, [])
        elif in_fence and current is not None:
            if FENCE.match(text) and not text.strip("`~ "):  # its closing fence
                blocks.append((current[0], current[1], "\n".join(current[2]) + "\n"))
                current = None
            else:
                current[2].append(text)
        elif not in_fence and MARKER.match(text.strip()):
            following = lines[number] if number < len(lines) else ""
            if not FENCE.match(following):
                fail(f"{path}:{number}: a docs-test marker must stand on the line right before a ``` fence")
    if current is not None:
        fail(f"{path}:{current[0]}: a runnable block is not closed")
    return blocks


def mirror_repository(build):
    """A fresh folder that looks like the repository: build/ is the build under test, every other
    top-level entry a link to the sources (so what a block writes lands in the folder)."""
    folder = tempfile.mkdtemp(prefix="magicvo-docs-")
    for entry in sorted(os.listdir(REPOSITORY)):
        if entry.startswith(".") or entry.startswith("build") or entry in ("runs", "data"):
            continue
        os.symlink(os.path.join(REPOSITORY, entry), os.path.join(folder, entry))
    os.symlink(os.path.realpath(build), os.path.join(folder, "build"))
    return folder


def run_blocks(build, path):
    blocks = runnable_blocks(path)
    if not blocks:
        fail(f"{path}: no runnable block (mark one with <!-- docs-test: run -->, or leave the file out)")
    folder = mirror_repository(build)
    try:
        for number, env, text in blocks:
            started = time.monotonic()
            script = os.path.join(folder, f".docs-block-{number}.sh")
            with open(script, "w", encoding="utf-8") as f:
                f.write(text)
            shown = " ".join(f"{k}={v}" for k, v in env.items())
            print(f"--- {os.path.relpath(path, REPOSITORY)}:{number}{' (' + shown + ')' if shown else ''}", flush=True)
            try:
                result = subprocess.run(["bash", "-euo", "pipefail", script], cwd=folder, env={**os.environ, **env},
                                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                        timeout=BLOCK_TIMEOUT_S)
                output, status = result.stdout, result.returncode
            except subprocess.TimeoutExpired as e:
                output, status = (e.stdout or b"").decode(errors="replace") if isinstance(e.stdout, bytes) else (e.stdout or ""), None
            seconds = time.monotonic() - started
            if status != 0:
                print(text, file=sys.stderr)
                print(output[-6000:], file=sys.stderr)
                reason = f"ran past {BLOCK_TIMEOUT_S} s" if status is None else f"exit status {status}"
                fail(f"{path}:{number}: the runnable block failed ({reason}, after {seconds:.1f} s); its text and output are above")
            print(f"    ok in {seconds:.1f} s", flush=True)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    print(f"check_docs: {len(blocks)} runnable block(s) of {os.path.relpath(path, REPOSITORY)} ran")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    links = commands.add_parser("links")
    links.add_argument("files", nargs="+")
    run = commands.add_parser("run")
    run.add_argument("--build", required=True)
    run.add_argument("file")
    arguments = parser.parse_args()
    if arguments.command == "links":
        check_links([os.path.realpath(f) for f in arguments.files])
    else:
        if not os.path.isfile(os.path.join(arguments.build, "magicvo")):
            fail(f"--build {arguments.build}: no magicvo program there")
        run_blocks(arguments.build, os.path.realpath(arguments.file))


if __name__ == "__main__":
    main()
