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


def test_the_study_file_example_is_valid_toml_and_a_valid_study():
    """The first TOML block of docs/studies.md (the annotated study file) was not TOML: a
    ``[base.vehicle]`` table after ``vehicle = "mintime2014"`` ("Cannot overwrite a value"), so a
    user copying it got an error before any check of the study."""
    import tomllib

    from core.study.spec import study_from_dict

    md = (ROOT / "docs" / "studies.md").read_text()
    block = md.split("## A study file", 1)[1].split("```toml", 1)[1].split("```", 1)[0]
    st = study_from_dict(tomllib.loads(block), source="docs/studies.md")
    cases = st.build_cases()
    assert len(cases) == 2 * 4 * 2
    veh = cases[0].scenario.vehicle_params()
    assert veh.name == "mintime2014" and veh.cog_height_m == 0.50
    assert {c.scenario.vehicle_params().mass_kg for c in cases} == {1000.0, 1100.0}
