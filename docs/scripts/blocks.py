"""Generated blocks of the documentation pages: markdown tables between ``<!-- BEGIN KIND NAME -->``
and ``<!-- END KIND NAME -->``, written by a docs script with ``--doc`` and compared with ``--check``."""

from __future__ import annotations

import argparse
import difflib
import sys
from pathlib import Path


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def markers(kind: str, name: str) -> tuple[str, str]:
    return f"<!-- BEGIN {kind} {name} -->", f"<!-- END {kind} {name} -->"


def block_of(text: str, kind: str, name: str) -> str:
    begin, end = markers(kind, name)
    if begin not in text or end not in text:
        raise SystemExit(f"the page has no block {begin} ... {end}")
    return text.split(begin, 1)[1].split(end, 1)[0].strip("\n")


def replace_block(text: str, kind: str, name: str, body: str) -> str:
    begin, end = markers(kind, name)
    head, rest = text.split(begin, 1)
    return f"{head}{begin}\n{body}\n{end}{rest.split(end, 1)[1]}"


def main(sections: dict, kind: str, description: str, argv=None, pages: dict | None = None) -> int:
    """The command line of a docs script whose ``sections`` (name -> function returning markdown) are
    the page's blocks of ``kind``: print them, write them into a page (--doc) or compare (--check).
    With ``pages`` (page file name -> its section names), a page given takes its own sections."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--doc", type=Path, help="write the sections into this page")
    p.add_argument("--check", type=Path, help="compare the sections with this page; exit 1 on a difference")
    p.add_argument("--only", help="comma-separated sections: " + ", ".join(sections))
    args = p.parse_args(argv)
    page = args.doc or args.check
    if args.only:
        names = [n.strip() for n in args.only.split(",")]
    elif pages is not None and page is not None:
        if page.name not in pages:
            p.error(f"{page} holds none of these sections; pages: {', '.join(pages)}")
        names = list(pages[page.name])
    else:
        names = list(sections)
    unknown = [n for n in names if n not in sections]
    if unknown:
        p.error(f"unknown section {unknown[0]!r}; sections: {', '.join(sections)}")
    text = page.read_text() if page else ""
    if page:
        for name in names:
            block_of(text, kind, name)                  # a missing block is an error before any run
    changed = []
    for name in names:
        body = sections[name]()
        if args.check:
            old = block_of(text, kind, name)
            if old != body:
                changed.append(name)
                sys.stdout.writelines(difflib.unified_diff((old + "\n").splitlines(True),
                                                           (body + "\n").splitlines(True), f"{page} ({name})", "now"))
                print()
        elif args.doc:
            text = replace_block(text, kind, name, body)
        else:
            print(f"## {name}\n\n{body}\n")
    if args.doc:
        args.doc.write_text(text)
    if changed:
        print(f"{len(changed)} section(s) differ from {page}: {', '.join(changed)}", file=sys.stderr)
        return 1
    return 0
