"""docs/studies.md's bundled-studies section agrees with the tables it links (docs/studies/*.csv)."""
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys_path = str(ROOT / "docs")


@pytest.mark.slow
def test_bundled_section_headlines_match_the_tables(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(sys_path)
    import studies as gen  # docs/studies.py

    from app.study_report import load_results
    from core.study.spec import load_study

    md = (ROOT / "docs" / "studies.md").read_text()
    section = md.split(gen.BEGIN, 1)[1].split(gen.END, 1)[0]
    files = sorted((ROOT / "assets" / "studies").glob("*.toml"))
    assert files
    for f in files:
        st = load_study(f)
        csv = ROOT / "docs" / "studies" / f"{st.name}.csv"
        if not csv.exists():
            pytest.fail(f"{csv.relative_to(ROOT)} missing: run docs/studies.py")
        d = tmp_path / st.name
        d.mkdir()
        shutil.copyfile(csv, d / "results.csv")
        shutil.copyfile(ROOT / "docs" / "studies" / f"{st.name}.json", d / "study.json")
        _, axes, rows = load_results(d)
        assert len(rows) == len(st.build_cases()), f"{st.name}: the table is not of the current study file"
        assert gen.headline(st.name, axes, rows) in section
        assert f"(studies/{st.name}.html)" in section and (ROOT / "docs" / "studies" / f"{st.name}.html").exists()
