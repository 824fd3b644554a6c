#!/usr/bin/env python3
"""A help2man include file with every `nailforce` subcommand's --help.

    cli-commands.py NAILFORCE OUT.h2m

Runs `NAILFORCE CMD --help` for every subcommand the top-level --help lists, and for theirs
in turn (CLI11's "Subcommands:" blocks), and writes a [COMMANDS] section: per command its
usage, description and options, as the program prints them. The man page so follows the
built program. Standard library only.
"""
import os
import re
import subprocess
import sys


def run_help(exe, words):
    # Run by bare name from its own directory so CLI11's "Usage:" shows "nailforce", not a path.
    env = dict(os.environ, PATH=os.path.dirname(os.path.abspath(exe)) + os.pathsep + os.environ.get("PATH", ""))
    r = subprocess.run([os.path.basename(exe), *words, "--help"], env=env, capture_output=True, text=True, check=True)
    return r.stdout


def subcommands(text):
    out, on = [], False
    for l in text.splitlines():
        if l.startswith("Subcommands:"):
            on = True
            continue
        if on:
            m = re.match(r"  (\S+)\s", l)
            if m:
                out.append(m.group(1))
            elif l and not l.startswith(" "):
                on = False
    return out


def esc(s):
    s = s.replace("\\", "\\e").replace("-", "\\-")
    return ("\\&" + s) if s[:1] in (".", "'") else s


def roff(words, text):
    lines = text.splitlines()
    out = [f'.SS "nailforce {" ".join(words)}"']
    desc, usage, i = [], None, 0
    while i < len(lines) and not lines[i].startswith("Usage:"):
        if lines[i].strip():
            desc.append(lines[i].strip())
        i += 1
    if i < len(lines):
        usage = lines[i][len("Usage:"):].strip()
        i += 1
    if usage:
        out += [".B", esc(usage)]
    if desc:
        out += [".PP", esc(" ".join(desc))]
    block = None
    for l in lines[i:]:
        if not l.strip():
            continue
        if not l.startswith(" "):
            block = l.rstrip(":")
            if block != "Subcommands":
                out += [".PP", f"\\fI{esc(block)}:\\fR"]
            continue
        if block == "Subcommands":
            continue  # each has its own subsection
        m = re.match(r"  (\S.*?)(?:\s{2,}(\S.*))?$", l)
        if l.startswith("   ") and out and out[-1] != ".TP":  # continuation of the previous description
            out.append(esc(l.strip()))
        elif m:
            out += [".TP", "\\fB" + esc(m.group(1)) + "\\fR"]
            if m.group(2):
                out.append(esc(m.group(2)))
    return out


def main():
    exe, dest = sys.argv[1], sys.argv[2]
    out = ["[COMMANDS]", "Each command's options, as \\fBnailforce COMMAND \\-\\-help\\fR prints them."]
    todo = [[c] for c in subcommands(run_help(exe, []))]
    while todo:
        words = todo.pop(0)
        text = run_help(exe, words)
        out += roff(words, text)
        todo[0:0] = [words + [c] for c in subcommands(text)]
    with open(dest, "w", encoding="utf-8") as f:
        f.write("\n".join(out) + "\n")


if __name__ == "__main__":
    sys.exit(main())
