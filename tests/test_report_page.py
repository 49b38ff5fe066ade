"""The one-page report: the quick reproduce run on small inputs, checked in headless Chromium
(every section heading present, every <img> decodes) and independently with matplotlib."""

from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess

import pytest
from click.testing import CliRunner

from mixedplatoon.cli import main
from mixedplatoon.experiments import catalog

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

MARK_IMAGES = """<script>
window.addEventListener('load', function () {
  var imgs = document.querySelectorAll('img'), ok = 0;
  imgs.forEach(function (im) {
    var good = im.complete && im.naturalWidth > 0 && im.naturalHeight > 0;
    im.setAttribute('data-decoded', good ? 'yes' : 'no');
    if (good) { ok += 1; }
  });
  document.body.setAttribute('data-images', imgs.length + ':' + ok);
});
</script>"""


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    res = CliRunner().invoke(main, ["reproduce", "--out", str(out), "--quick", "--controllers",
                                    "ctg", "--max-leaders", "1"])
    assert res.exit_code == 0, res.output + repr(res.exception)
    return out


def _titles() -> list[str]:
    return [catalog.get(n).TITLE for n in catalog.EXPERIMENTS] + ["Data counts",
                                                                   "Compute cost"]


def test_page_is_self_contained_with_paper_numbers(report):
    text = (report / "report.html").read_text()
    assert "src=\"data:image/png;base64," in text
    assert not re.search(r'src="(?!data:)', text)  # nothing loaded from elsewhere
    for t in _titles():
        assert f"<h2>{t.replace('&', '&amp;')}</h2>" in text
    for paper_number in ("36.3", "53.9", "11.8", "3.87", "8.14", "2.74", "7.38"):
        assert paper_number in text
    assert "Known causes of differences" in text
    assert "ml/s" in text


def test_embedded_pngs_decode(report):
    import matplotlib.image as mpimg

    text = (report / "report.html").read_text()
    blobs = re.findall(r'src="data:image/png;base64,([^"]+)"', text)
    assert len(blobs) >= 15
    for b in blobs:
        img = mpimg.imread(io.BytesIO(base64.b64decode(b)), format="png")
        assert img.shape[0] > 50 and img.shape[1] > 50


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")
def test_page_in_headless_chromium(report, tmp_path):
    text = (report / "report.html").read_text()
    n_img = text.count("<img ")
    page = tmp_path / "page.html"
    page.write_text(text.replace("</body>", MARK_IMAGES + "</body>"))
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}",
           "--virtual-time-budget=10000", "--dump-dom", page.as_uri()]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120).stdout
    for t in _titles():
        assert re.search(r"<h2>\s*" + re.escape(t.replace("&", "&amp;")) + r"\s*</h2>", dom), t
    m = re.search(r'data-images="(\d+):(\d+)"', dom)
    assert m, "the image check script did not run"
    total, ok = int(m.group(1)), int(m.group(2))
    assert total == n_img and total >= 15
    assert ok == total, f"{total - ok} images did not decode"
    assert 'data-decoded="no"' not in dom
