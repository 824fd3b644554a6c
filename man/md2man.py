#!/usr/bin/env python3
"""Turns sections of the project's Markdown docs into a man page (roff, man macros).

    md2man.py --name NAME --section N --summary TEXT [--synopsis TEXT]
              [--doc FILE[#HEADING] ...] [--example FILE] [--see-also TEXT] -o OUT

Each --doc is a Markdown file, or one of its "## HEADING" sections (the heading and what
follows up to the next heading of its level or higher). The first --doc's text before its
first subheading is the DESCRIPTION; its "##" headings become sections (.SH), "###" ones
subsections (.SS). Handles the Markdown the docs use: paragraphs, `code`, **bold**, *italic*,
[links](target), "- " lists, ``` blocks, and pipe tables (each row a tagged paragraph: the
first cell the tag, the others "header: cell"). Standard library only; deterministic.
"""
import argparse
import re
import sys

# Links to docs that have a man page of their own point at the page.
MAN_OF = {"protocol.md": "nailforce-protocol(7)", "daemon.md": "nailforced(8)", "cli.md": "nailforce(1)"}


def esc(s):
    s = s.replace("\\", "\\e")
    # Non-ASCII (≤, —, σ, ...) as groff's \[uXXXX], so no reader depends on the locale.
    return "".join(c if ord(c) < 128 else f"\\[u{ord(c):04X}]" for c in s)


def inline(s):
    s = esc(s)
    out, i = [], 0
    # code spans first (their content is literal), then links, bold, italic.
    parts = re.split(r"(`[^`]*`)", s)
    for p in parts:
        if p.startswith("`") and p.endswith("`") and len(p) >= 2:
            out.append("\\fB" + p[1:-1].replace("-", "\\-") + "\\fR")
            continue
        def link(m):
            text, target = m.group(1), m.group(2)
            base = target.split("#")[0].split("/")[-1]
            if base in MAN_OF:
                return f"{text} ({MAN_OF[base]})"
            if base.endswith(".toml"):
                return f"{text} (/usr/share/doc/nailforce/examples/{base})"
            if base.endswith(".md"):
                return f"{text} (/usr/share/doc/nailforce/{base})"
            return text
        p = re.sub(r"\[([^\]]+)\]\(([^)]+)\)", link, p)
        p = re.sub(r"\*\*([^*]+)\*\*", r"\\fB\1\\fR", p)
        p = re.sub(r"(?<![\w*])\*([^*\s][^*]*)\*(?![\w*])", r"\\fI\1\\fR", p)
        out.append(p)
    return "".join(out)


def line_out(s):
    """A text line safe for roff: no leading '.' or "'" (a request)."""
    return ("\\&" + s) if s[:1] in (".", "'") else s


def section_of(text, heading):
    lines = text.splitlines()
    for i, l in enumerate(lines):
        m = re.match(r"(#+)\s+(.*)", l)
        if m and m.group(2).strip() == heading:
            level = len(m.group(1))
            body = []
            for l2 in lines[i + 1:]:
                m2 = re.match(r"(#+)\s", l2)
                if m2 and len(m2.group(1)) <= level:
                    break
                body.append(l2)
            return level, body
    raise SystemExit(f"md2man: no heading {heading!r}")


def cells(row):
    row = row.strip()
    if row.startswith("|"):
        row = row[1:]
    if row.endswith("|"):
        row = row[:-1]
    # a \| inside a cell is a literal bar
    return [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", row)]


def convert(lines, base_level, out):
    """Markdown lines → roff lines. base_level: the heading level that maps to .SH."""
    para = []
    i = 0

    def flush():
        if para:
            out.append(".PP")
            out.append(line_out(inline(" ".join(para))))  # joined: a `code` span may cross lines
            para.clear()

    while i < len(lines):
        l = lines[i]
        m = re.match(r"(#+)\s+(.*)", l)
        if m:
            flush()
            level = len(m.group(1))
            title = inline(m.group(2).strip())
            out.append((".SH " if level <= base_level else ".SS ") + '"' + (title.upper() if level <= base_level else title) + '"')
            i += 1
            continue
        if l.startswith("```"):
            flush()
            out.extend([".PP", ".RS 2", ".nf"])
            i += 1
            while i < len(lines) and not lines[i].startswith("```"):
                out.append(line_out(esc(lines[i])))
                i += 1
            out.extend([".fi", ".RE"])
            i += 1
            continue
        if l.lstrip().startswith("|"):
            flush()
            rows = []
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                rows.append(cells(lines[i]))
                i += 1
            header, body = rows[0], [r for r in rows[1:] if not all(re.fullmatch(r":?-+:?", c) for c in r)]
            for r in body:
                out.append(".TP")
                out.append(line_out(inline(r[0]) or "\\&"))
                rest = []
                for h, c in zip(header[1:], r[1:]):
                    if c:
                        rest.append((inline(h) + ": " if h and len(header) > 2 else "") + inline(c))
                out.append(line_out("; ".join(rest) or "\\&"))
            continue
        if re.match(r"\s*[-*] ", l):
            flush()
            item = [re.sub(r"^\s*[-*] ", "", l)]
            i += 1
            while i < len(lines) and lines[i].startswith("  ") and lines[i].strip() and not re.match(r"\s*[-*] ", lines[i]):
                item.append(lines[i].strip())
                i += 1
            out.append(".IP \\(bu 2")
            out.append(line_out(inline(" ".join(item))))
            continue
        if not l.strip():
            flush()
            i += 1
            continue
        para.append(l.strip())
        i += 1
    flush()


def main():
    a = argparse.ArgumentParser()
    a.add_argument("--name", required=True)
    a.add_argument("--section", required=True)
    a.add_argument("--summary", required=True)
    a.add_argument("--synopsis")
    a.add_argument("--doc", action="append", default=[])
    a.add_argument("--example")
    a.add_argument("--files", action="append", default=[], help="PATH=TEXT")
    a.add_argument("--see-also")
    a.add_argument("--version", required=True)
    a.add_argument("-o", "--output", required=True)
    args = a.parse_args()
    out = [f'.\\" Generated by man/md2man.py from {", ".join(args.doc)}; do not edit.',
           f'.TH "{args.name.upper()}" "{args.section}" "" "nailforce {args.version}" "nailforce"',
           ".SH NAME", f"{args.name} \\- {esc(args.summary)}"]
    if args.synopsis:
        out += [".SH SYNOPSIS", line_out(inline(args.synopsis))]
    for n, d in enumerate(args.doc):
        path, _, heading = d.partition("#")
        text = open(path, encoding="utf-8").read()
        if heading:
            level, body = section_of(text, heading)
        else:
            body = text.splitlines()
            level = 1
            if body and body[0].startswith("# "):
                body = body[1:]
        if n == 0:
            out.append(".SH DESCRIPTION")
        elif heading:
            out.append(f'.SH "{inline(heading).upper()}"')
        convert(body, level + 1, out)
    if args.example:
        out += [".SH EXAMPLE", f"The configuration the package installs ({esc(args.example.split('=')[0])}):",
                ".PP", ".RS 2", ".nf"]
        out += [line_out(esc(l)) for l in open(args.example.split("=", 1)[1], encoding="utf-8").read().splitlines()]
        out += [".fi", ".RE"]
    if args.files:
        out.append(".SH FILES")
        for f in args.files:
            p, _, t = f.partition("=")
            out += [".TP", f"\\fI{esc(p)}\\fR", line_out(inline(t))]
    if args.see_also:
        out += [".SH SEE ALSO", line_out(inline(args.see_also))]
    with open(args.output, "w", encoding="utf-8") as f:
        f.write("\n".join(out) + "\n")


if __name__ == "__main__":
    sys.exit(main())
