"""The report's files: the same data gives the same bytes, and REPORT.md's regenerate command
writes it again."""

import re
import shlex

import pytest

from fluidbench.cli import main


@pytest.fixture(scope="module")
def two_devices(tmp_path_factory):
    """Rows of one small sweep, in two folders, under two device labels."""
    base = tmp_path_factory.mktemp("rows")
    for label in ("a", "b"):
        assert main(["run", "sorting", "--quick", "--set", "N=1024,2048", "--variants",
                     "bitonic,counting", "--device-label", label, "--out",
                     str(base / label)]) == 0
    return base


def test_unchanged_data_gives_byte_identical_figures_and_tables(two_devices, capsys):
    csvs = [str(two_devices / d / "data" / "sorting.csv") for d in ("a", "b")]
    out = two_devices / "report"
    assert main(["report", *csvs, "--out", str(out)]) == 0
    files = sorted(p for p in out.rglob("*") if p.suffix in (".svg", ".png", ".md")
                   and p.name != "REPORT.md")
    assert any(p.suffix == ".svg" for p in files)
    first = {p: p.read_bytes() for p in files}
    assert main(["report", *csvs, "--out", str(out)]) == 0
    changed = [p.name for p in files if p.read_bytes() != first[p]]
    assert not changed, f"rewritten with other bytes: {changed}"


def test_report_md_names_the_command_that_regenerates_it(two_devices, capsys, monkeypatch):
    monkeypatch.chdir(two_devices)
    assert main(["report", "a/data/sorting.csv", "b/data/sorting.csv", "--out", "D"]) == 0
    text = (two_devices / "D" / "REPORT.md").read_text()
    command = re.search(r"regenerate with `([^`]*)`", text).group(1)
    assert command == "fluidbench report a/data/sorting.csv b/data/sorting.csv --out D"
    (two_devices / "D" / "REPORT.md").unlink()
    assert main(shlex.split(command)[1:]) == 0
    again = (two_devices / "D" / "REPORT.md").read_text()
    strip = lambda t: re.sub(r"at \S+ from", "", t)  # noqa: E731  (the generation time)
    assert strip(again) == strip(text)
    # a report of the default CSVs says so, and make reproduce-figures writes it too
    assert main(["report", "--out", "a"]) == 0
    assert "regenerate with `fluidbench report --out a`." in (two_devices / "a" /
                                                              "REPORT.md").read_text()


def test_speed_accuracy_has_one_shared_x_label(tmp_path, monkeypatch):
    import pandas as pd

    from fluidbench.bench import plots
    from fluidbench.bench import speed_accuracy as sa

    figures = []
    monkeypatch.setattr(plots, "save", lambda fig, out, name: figures.append(fig) or [])
    table = pd.DataFrame({"cost": [1.0, 2.0, 3.0], "query": ["cell27"] * 3,
                          "recall": [0.5, 0.9, 1.0], "density_error": [0.1, 0.01, 0.001]})
    sa.plot(table, tmp_path)
    (fig,) = figures
    assert len(fig.axes) == 2
    assert [ax.get_xlabel() for ax in fig.axes] == ["", ""]
    assert fig.get_supxlabel().startswith("compute s per simulated s")
