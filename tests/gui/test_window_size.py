"""The first-start window fits the screen it opens on."""

from curator_gui.main_window import DEFAULT_WINDOW_SIZE, initial_window_size


def test_initial_size_is_the_default_where_it_fits_and_smaller_where_not():
    assert initial_window_size(None) == DEFAULT_WINDOW_SIZE
    assert initial_window_size((1920, 1080)) == DEFAULT_WINDOW_SIZE
    # a 1024 x 700 laptop screen: the window and its frame fit on it
    w, h = initial_window_size((1024, 700))
    assert w <= 1024 and h + 32 <= 700 and (w, h) == (1008, 652)
    # never below a usable minimum, however small the reported screen
    assert initial_window_size((300, 200)) == (640, 480)


def test_main_window_opens_within_the_screen(qtbot):
    from curator_gui.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    avail = w.screen().availableGeometry()  # the offscreen platform's screen: 800 x 800
    assert avail.width() < DEFAULT_WINDOW_SIZE[0]
    assert w.width() <= avail.width() and w.height() <= avail.height()
    assert (w.width(), w.height()) == initial_window_size((avail.width(), avail.height()))
