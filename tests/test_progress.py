"""Progress bars in a log or a pipe: one whole line per report, each count once."""

import io
import subprocess
import sys
import textwrap
from pathlib import Path

from tqdm import tqdm

from fcca_mj.progress import LogBar, progress_bar

ROOT = Path(__file__).resolve().parent.parent


def test_a_log_gets_one_line_per_count_and_no_redraws():
    log = io.StringIO()
    bar = progress_bar(total=4, desc="eval", unit="ep", leave=False, file=log, log_interval=0)
    assert isinstance(bar, LogBar)
    for _ in range(4):
        bar.update(1)
        bar.set_postfix(success="0.50")  # refreshes: must not repeat the count
        bar.refresh()
        tqdm.write("a message", file=io.StringIO())  # tqdm clears and redraws bars around a write
    bar.close()
    text = log.getvalue()
    assert "\r" not in text and text.endswith("\n")
    counts = [line.split()[1] for line in text.splitlines()]
    assert counts == ["0/4", "1/4", "2/4", "3/4", "4/4"], text


def test_the_interval_holds_for_explicit_refreshes_and_the_last_count_shows():
    log = io.StringIO()
    bar = progress_bar(total=1000, desc="train", unit="step", file=log, log_interval=3600)
    for _ in range(1000):
        bar.update(1)
        bar.refresh()
    bar.close()
    assert [line.split()[1] for line in log.getvalue().splitlines()] == ["0/1000", "1000/1000"]


def test_a_terminal_keeps_the_tqdm_bar():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    bar = progress_bar(total=2, file=Terminal())
    assert type(bar) is tqdm
    bar.close()


def test_stderr_piped_to_a_file_reads_as_lines(tmp_path):
    script = textwrap.dedent("""
        from fcca_mj.progress import progress_bar
        bar = progress_bar(total=3, desc="eval", unit="ep", log_interval=0)
        for _ in range(3):
            bar.update(1)
            bar.refresh()
        bar.close()
        """)
    with open(tmp_path / "stderr.log", "w") as err:
        subprocess.run([sys.executable, "-c", script], cwd=ROOT, stderr=err, check=True, timeout=60)
    text = (tmp_path / "stderr.log").read_text()
    assert "\r" not in text
    assert [line.split()[1] for line in text.splitlines()] == ["0/3", "1/3", "2/3", "3/3"], text
