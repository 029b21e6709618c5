import itertools
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_cli_docs_are_current():
    """docs/cli.md is generated from the typer app; regenerate with scripts/gen_cli_docs.py."""
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "gen_cli_docs.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr


def test_help_is_fast_and_light():
    """`elsd --help` must not import torch, cv2 or h5py."""
    code = "import sys, elsd_cli.app; print(' '.join(m for m in ('torch', 'cv2', 'h5py') if m in sys.modules))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "", r.stdout + r.stderr


def test_api_is_lazy():
    code = (
        "import sys, elsd_core; assert 'torch' not in sys.modules; "
        "from elsd_core import Detector, match, load_image; assert Detector.__name__ == 'Detector'"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_getting_started_commands_write_only_to_the_scratch_folder():
    """Every file that docs/getting-started.md's `elsd` commands write (-o, --overlay,
    --overlay-dir, a shell redirect) is under $OUT, so the checkout stays clean."""
    import re
    import shlex

    text = (ROOT / "docs" / "getting-started.md").read_text()
    commands = [ln[2:] for ln in text.splitlines() if ln.startswith("$ ") and "pip install" not in ln]
    assert "OUT=$(mktemp -d)" in commands
    outputs = []
    for cmd in commands:
        words = shlex.split(cmd.split("#")[0] if "printf" not in cmd else cmd.replace("\\n", ""))
        for flag, value in itertools.pairwise(words):
            if flag in ("-o", "--output", "--overlay", "--overlay-dir", ">"):
                outputs.append(value)
    assert len(outputs) >= 6, outputs
    assert all(re.match(r"\$OUT/", o) for o in outputs), outputs


def test_result_tables_are_those_of_their_files():
    """Every table between ``<!-- results FILE SECTION -->`` markers in the README and the
    docs equals what its committed result file gives (scripts/results_tables.py)."""
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "results_tables.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr


def test_result_tables_check_fails_on_an_edited_figure(tmp_path):
    import json

    src = tmp_path / "r.json"
    src.write_text(json.dumps({"detection": [{"method": "lsd", "sAP10": 9.12}]}))
    doc = tmp_path / "doc.md"
    table = "| method | sAP10 |\n|---|---|\n| lsd | {} |\n"
    doc.write_text(f"<!-- results {src} detection method,sAP10 -->\n{table.format('9.12')}<!-- /results -->\n")
    script = [sys.executable, str(ROOT / "scripts" / "results_tables.py"), "--check", str(doc)]
    assert subprocess.run(script, capture_output=True).returncode == 0
    doc.write_text(doc.read_text().replace("9.12", "9.5"))
    assert subprocess.run(script, capture_output=True).returncode == 1


def test_result_tables_keep_rows_whose_names_hold_spaces(tmp_path):
    import json

    src = tmp_path / "r.json"
    rows = [{"method": "a", "x": 1}, {"method": "a --no-refine", "x": 2}, {"method": "b", "x": 3}]
    src.write_text(json.dumps({"detection": rows}))
    doc = tmp_path / "doc.md"
    doc.write_text(f"<!-- results {src} detection method,x a~--no-refine,b -->\n<!-- /results -->\n")
    script = [sys.executable, str(ROOT / "scripts" / "results_tables.py"), str(doc)]
    assert subprocess.run(script, capture_output=True).returncode == 0
    table = doc.read_text().splitlines()[1:-1]
    assert table == ["| method | x |", "|---|---|", "| a --no-refine | 2 |", "| b | 3 |"]
