"""The repository stands alone: its physics reference is docs/model.md, every
"model.md §N" citation names a section that exists and covers the cited topic, and no
document or source file links outside the repository."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SECTIONS = {
    1: "Particles",
    2: "Force-coupling method",
    3: "Squirmers",
    4: "Steric barrier",
    5: "Brownian motion",
    6: "Analysis definitions",
    7: "The paper's scenes",
    8: "Facts that shape a fast implementation",
    9: "Films between stress-free walls",
}

# a word each citing comment uses, that the section it cites must contain (topic check)
TOPICS = {
    2: (
        "mobility",
        "envelope",
        "Gaussian",
        "Nyquist",
        "rotation",
        "FCM",
        "stresslet",
        "Stokes",
        "grid",
        "lattice",
        "Delta",
        "Theta",
        "A(r)",
    ),
    3: ("squirm", "beat", "Guasto", "Blake", "stresslet", "gait", "shape"),
    4: ("barrier", "Dance"),
    5: ("Brownian", "random", "drift", "noise", "fluctuat", "Philox", "i.i.d", "Stokes–Einstein", "stress"),
    7: ("a_sw", "squirmer suspensions"),
    8: ("x - Y", "pass", "polynomial", "d = x - Y"),
}


def tracked_text_files():
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    for name in out.split():
        p = ROOT / name
        if p.suffix in {".py", ".md", ".toml", ".txt", ".json", ".cfg"} or p.name == "run":
            if p.is_file():
                yield p


def model_sections():
    text = (ROOT / "docs" / "model.md").read_text()
    heads = re.findall(r"^## (\d)\. (.+)$", text, re.M)
    parts = re.split(r"^## \d\. .+$", text, flags=re.M)
    return {int(n): (title, body) for (n, title), body in zip(heads, parts[1:])}


def test_model_md_has_the_cited_sections():
    secs = model_sections()
    assert sorted(secs) == list(range(1, 10))
    for n, title in SECTIONS.items():
        assert secs[n][0].startswith(title), (n, secs[n][0])


def test_every_citation_points_to_a_section_on_its_topic():
    secs = model_sections()
    cites = 0
    for p in tracked_text_files():
        if p.name == "model.md" or p.name == "test_docs.py":
            continue
        lines = p.read_text(errors="replace").splitlines()
        for k, line in enumerate(lines):
            for m in re.finditer(r"model\.md §(\d)(?:[-–](\d))?", line):
                lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
                cites += 1
                assert 1 <= lo <= hi <= 9, (p, k + 1, line)
                context = " ".join(lines[max(0, k - 3) : k + 4])
                if lo == hi and lo in TOPICS:
                    words = [w for w in TOPICS[lo] if w.lower() in context.lower()]
                    assert words, (p, k + 1, line)  # the comment talks about the section's topic
                    assert any(w.lower() in secs[lo][1].lower() for w in words), (p, k + 1, words)
    assert cites >= 40


def test_nothing_links_outside_the_repository():
    for p in tracked_text_files():
        if p.name == "test_docs.py":
            continue
        text = p.read_text(errors="replace")
        assert "shared/" not in text, p
        assert "/work/" not in text, p
        if p.suffix == ".md":
            for target in re.findall(r"\]\(([^)]+)\)", text):
                assert not target.startswith(("../", "/")), (p, target)
                if "://" in target:
                    continue
                path = (p.parent / target.split("#")[0]).resolve()
                assert path.exists() and ROOT in path.parents, (p, target)


def test_model_md_cites_its_literature():
    text = (ROOT / "docs" / "model.md").read_text()
    for ref in (
        "Maxey & Patel 2001",
        "Lomholt & Maxey 2003",
        "Keaveny 2014",
        "Delmotte & Keaveny 2015",
        "Delmotte et al. 2015b",
        "Blake 1971",
        "Ishikawa et al. 2006",
        "Dance et al. 2004",
        "Hasimoto 1959",
        "Leptos et al. 2009",
        "Thiffeault 2015",
        "Guasto et al. 2010",
        "Salmon et al. 2011",
        "Lopez & Lauga 2014",
        "Kurtuldu et al. 2011",
    ):
        assert text.count(ref) >= 2, ref  # cited in the text and listed under Literature


def test_every_test_a_document_cites_exists():
    """docs/*.md and the README cite tests as `tests/FILE.py::NAME` (NAME may end in `*`, a
    prefix, or carry a parametrisation): each file and test function must exist, so that a
    renamed or removed test cannot leave a document vouching for nothing."""
    cited = set()
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = doc.read_text()
        for m in re.finditer(r"`tests/(\w+)\.py((?:::\w+\*?(?:\[[^\]`]*\])?)?)`", text):
            cited.add((doc.name, m.group(1), m.group(2)))
        # a row may go on with further `::name` of the same file
        for m in re.finditer(r"`tests/(\w+)\.py::[^`]+`((?:, `::\w+\*?`)+)", text):
            for name in re.findall(r"`(::\w+\*?)`", m.group(2)):
                cited.add((doc.name, m.group(1), name))
    assert cited
    missing = []
    for doc, module, name in sorted(cited):
        path = ROOT / "tests" / f"{module}.py"
        if not path.exists():
            missing.append(f"{doc}: tests/{module}.py")
            continue
        if not name:
            continue
        func = re.sub(r"\[.*$", "", name[2:])
        defs = re.findall(r"^def (test\w*)", path.read_text(), re.M)
        ok = any(d.startswith(func[:-1]) for d in defs) if func.endswith("*") else func in defs
        if not ok:
            missing.append(f"{doc}: tests/{module}.py{name}")
    assert not missing, missing
