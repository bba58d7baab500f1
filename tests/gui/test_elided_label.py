"""The one-line label that ends in "…" instead of being cut where a row is too narrow."""

from __future__ import annotations

from curator_gui.widgets.elided_label import ElidedLabel

TEXT = "12 yours, 88 automatic"


def test_the_whole_text_where_it_fits_and_an_ellipsis_where_not(qtbot):
    label = ElidedLabel(TEXT)
    qtbot.addWidget(label)
    full = label.fontMetrics().horizontalAdvance(TEXT)
    label.resize(full + 20, 20)
    assert label.shown_text() == TEXT
    label.resize(full // 2, 20)
    short = label.shown_text()
    assert short.endswith("…") and TEXT.startswith(short[:-1]) and len(short) < len(TEXT)
    assert label.fontMetrics().horizontalAdvance(short) <= full // 2
    # Whatever is drawn, the tooltip holds the whole text, also after a change.
    label.setText("3 yours, 0 automatic")
    assert label.toolTip() == "3 yours, 0 automatic"


def test_it_gives_way_to_its_neighbours_and_draws_in_its_style_colour(qtbot):
    import numpy as np

    label = ElidedLabel(TEXT)
    qtbot.addWidget(label)
    # An Ignored width policy: a row of buttons beside it keeps its room.
    assert label.sizePolicy().horizontalPolicy().name == "Ignored"
    label.setStyleSheet("color: rgb(255, 0, 0); background: rgb(0, 0, 0)")
    label.resize(70, 24)
    label.show()
    qtbot.waitExposed(label)
    img = label.grab().toImage().convertToFormat(label.grab().toImage().Format.Format_RGB888)
    px = np.frombuffer(bytes(img.constBits()), np.uint8)[: img.height() * img.bytesPerLine()]
    px = px.reshape(img.height(), img.bytesPerLine())[:, : 3 * img.width()].reshape(img.height(), img.width(), 3)
    red = (px[..., 0] > 120) & (px[..., 1] < 80) & (px[..., 2] < 80)
    # The elided text is drawn, in the style sheet's colour (the step's muted grey in use).
    assert red.sum() > 20


def test_a_job_bar_of_fixed_height_shows_its_label_whole(qtbot):
    # The Preview keeps its job bar at one button's height; its wrapped label showed the
    # halves of two lines ("Transferring d0 (sparse)") beside the bar at 1024 px.
    import threading

    from curator_gui.widgets.tools import JobBar

    job = JobBar()
    qtbot.addWidget(job)
    job.setFixedHeight(max(job.cancel_button.sizeHint().height(), 22))
    job.resize(700, job.height())
    job.show()
    qtbot.waitExposed(job)
    release = threading.Event()
    job.run(lambda progress=None: release.wait(10), label="Transferring d0 (sparse)", progress=False)
    qtbot.wait(50)
    assert job.label.shown_text() == "Transferring d0 (sparse)"
    assert job.label.height() >= job.label.fontMetrics().height()
    # Too little room: one line ending in "…", never a cut second line.
    job.resize(300, job.height())
    job.label.setText("Leave-one-out evaluation of theobald, ridge, sparse and gp")
    qtbot.wait(50)
    assert job.label.shown_text().endswith("…") and job.label.wordWrap() is False
    release.set()
    qtbot.waitUntil(lambda: not job.busy, timeout=10_000)
