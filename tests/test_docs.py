"""README, docs/ and benchmarks/README.md: every relative link resolves, down to its anchor."""

import re
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
DOCUMENTS += [ROOT / "benchmarks" / "README.md"]

FENCE = re.compile(r"^\s*(```|~~~)")
HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
# [text](target) and [text](target "title"); images too. Not inside inline code.
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
INLINE_CODE = re.compile(r"`[^`]*`")


def _prose(text: str):
    """(line number, line) of the lines outside fenced code blocks."""
    fenced = False
    for number, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            yield number, line


def slug(heading: str) -> str:
    """GitHub's anchor of a heading's text (github-slugger): the rendered text, lower case,
    punctuation removed, spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text
    text = text.replace("`", "").lower()
    kept = []
    for char in text:
        category = unicodedata.category(char)
        if char in " -" or category[0] in "LMN" or category == "Pc":
            kept.append(char)
    return "".join(kept).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading's anchor in a Markdown file, repeats numbered as GitHub numbers them."""
    seen: dict[str, int] = {}
    out = set()
    for _, line in _prose(path.read_text()):
        match = HEADING.match(line)
        if not match:
            continue
        base = slug(match.group(2))
        count = seen.get(base, 0)
        seen[base] = count + 1
        out.add(base if count == 0 else f"{base}-{count}")
    return out


def links(path: Path):
    """(line number, target) of every link in a Markdown file's prose."""
    for number, line in _prose(path.read_text()):
        for match in LINK.finditer(INLINE_CODE.sub("", line)):
            yield number, match.group(1)


def broken_links(path: Path, root: Path = ROOT) -> list[str]:
    """The links of `path` that point at no file, or at no heading of a Markdown file (each
    named by its place, relative to `root`)."""
    broken = []
    for number, target in links(path):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        where = f"{path.relative_to(root)}:{number}: {target}"
        if not dest.exists():
            broken.append(f"{where} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{where} (no such heading in {dest.relative_to(root)})")
        elif anchor and dest.suffix != ".md":
            broken.append(f"{where} (an anchor into a file that is not Markdown)")
    return broken


def test_slugs_are_githubs():
    assert slug("Check one file") == "check-one-file"
    assert slug("`jaxfault.sensors` and `jaxfault.rig`") == "jaxfaultsensors-and-jaxfaultrig"
    assert slug("`configs/`") == "configs"
    assert slug("Simulator: realism and speed") == "simulator-realism-and-speed"
    assert slug("A rig or fine-tuning?") == "a-rig-or-fine-tuning"
    assert slug("Audit a fleet's logs") == "audit-a-fleets-logs"


@pytest.mark.parametrize("path", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_link_resolves(path):
    broken = broken_links(path)
    assert not broken, "broken links:\n" + "\n".join(broken)


def test_a_broken_link_is_found(tmp_path):
    (tmp_path / "other.md").write_text("# Other\n\n## Its part\n\n## Its part\n")
    page = tmp_path / "page.md"
    page.write_text(
        "# Page\n\n## A `code` heading\n\n"
        "[ok](#a-code-heading) [ok](other.md#its-part-1) [ok](other.md) [ok](https://x.org)\n"
        "`[not a link](#nowhere)`\n```\n[in a fence](#nowhere)\n```\n"
        "[bad](#nowhere) [bad](other.md#its-part-2) [bad](missing.md)\n"
    )
    found = broken_links(page, root=tmp_path)
    assert [line.split(": ", 1)[1].split(" (")[0] for line in found] == [
        "#nowhere",
        "other.md#its-part-2",
        "missing.md",
    ]


def test_readmes_check_sample_is_what_check_prints(realdata, capsys):
    """README's sample output of ``python -m jaxfault.check`` on the shared sweeps is what the
    command prints today: a stale sample misleads the first user who compares."""
    from jaxfault.check import main

    readme = (ROOT / "README.md").read_text()
    command = re.search(r"python -m jaxfault\.check (\.\./shared/realdata/\S+ \\\n[^\n]+)", readme)
    argv = command.group(1).replace("\\\n", " ").split()
    sample = readme[command.end() :].split("```text\n", 1)[1].split("```", 1)[0]
    shared = "../shared/realdata/"
    argv = [str(realdata / a[len(shared) :]) if a.startswith(shared) else a for a in argv]
    assert main(argv) == 0
    printed = capsys.readouterr().out.replace(str(realdata) + "/", shared)
    assert printed == sample
