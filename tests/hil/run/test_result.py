"""hil.run.result: Progress prints every percentage once."""

from __future__ import annotations


def test_progress_prints_every_percentage_once():
    import io
    import re

    from hil.run.result import Progress

    for total, step in ((150.0, 0.02), (3.0, 0.02), (7.3, 0.004)):
        buf = io.StringIO()
        bar = Progress(total, stream=buf)
        n = round(total / step)
        for k in range(n + 1):
            bar.update(k * step)
        pcts = [int(m) for m in re.findall(r"\]\s+(\d+)%", buf.getvalue())]
        expected = sorted({int(100 * min(max(k * step / total, 0.0), 1.0)) for k in range(n + 1)})
        assert pcts == expected
