"""The main window: project, workflow steps, browser docks, menus, status bar."""

from __future__ import annotations

import os
from pathlib import Path

import shiboken6
from PySide6.QtCore import QByteArray, QSize, Qt, QThreadPool, QTimer, QUrl
from PySide6.QtGui import QAction, QDesktopServices, QKeySequence
from PySide6.QtWidgets import (
    QDockWidget,
    QFileDialog,
    QFrame,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QMainWindow,
    QProgressBar,
    QPushButton,
    QScrollArea,
    QStackedWidget,
    QToolBar,
    QUndoView,
    QVBoxLayout,
    QWidget,
)

from aamcore.errors import AamError, Cancelled
from aamcore.project.lock import editor_owner, hold_editor
from aamcore.project.project import Project
from aamcore.steps.landmarks import read_import, suggest_landmarks
from curator_gui import keymap
from curator_gui.errors import ERROR_FILTERS, ask, gui_terms, show_error, show_info, show_message
from curator_gui.model import actions
from curator_gui.model.frames import FrameCache
from curator_gui.model.readiness import BUILD, build_blocker, project_status
from curator_gui.model.session import EditorSession
from curator_gui.model.store import FrameKey
from curator_gui.new_project_dialog import VIDEO_FILTER, NewProjectDialog
from curator_gui.settings import add_recent_project, last_frame, make_settings, recent_projects, set_last_frame
from curator_gui.steps import STEP_CLASSES
from curator_gui.undo import QtUndoStack
from curator_gui.watcher import ProjectWatcher
from curator_gui.welcome import WelcomePage
from curator_gui.widgets.browser import FrameStrip, SubjectTree, ThumbnailWorker
from curator_gui.widgets.needs import BUILD_HELP, status_html
from curator_gui.workers import Worker, start

#: Most height of the status panel in the side dock (it scrolls beyond).
STATUS_MAX = 230
#: Prefetch this many frames either side of the current one (cheap: the clip decode warms the cache anyway).
PREFETCH = 3

#: The window's size on first start (no saved layout), on a screen that has room.
DEFAULT_WINDOW_SIZE = (1280, 820)
#: Room left around the window for the window manager's frame and title bar.
FRAME_MARGIN = (16, 48)


def initial_window_size(available=None) -> tuple:
    """The first-start window size: :data:`DEFAULT_WINDOW_SIZE`, made smaller on a screen
    whose available area (``(width, height)``, None: unknown) cannot hold it with its frame,
    so that a laptop at 1024 x 700 gets a window it can see whole (saved layouts are
    restored by Qt, which keeps them on screen)."""
    w, h = DEFAULT_WINDOW_SIZE
    if available is None:
        return w, h
    aw, ah = available
    return max(min(w, aw - FRAME_MARGIN[0]), 640), max(min(h, ah - FRAME_MARGIN[1]), 480)


#: Help > User guide: the GUI's manual, beside the package in a source checkout.
USER_GUIDE = Path(__file__).resolve().parents[1] / "docs" / "GUI.md"


def about_text() -> str:
    """Help > About: the version and where the method comes from."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("aam-curator")
    except PackageNotFoundError:
        v = "(a development copy)"
    return (f"AAM Curator {v}\n\n"
            "Facial performance transfer with Active Appearance Models, after A. Asthana, "
            "M. Delahunty, A. Dhall and R. Goecke, \"Facial Performance Transfer via Deformable "
            "Models and Parametric Correspondence\".\n\n"
            "The library is aamcore (also a command line: aamcore --help); this window is curator_gui.")


class StepStack:
    """The workflow steps: one page each in a ``QStackedWidget``, each built on first use.

    Building a step can be costly (plots, tables), and most sessions never visit
    most steps, so a page starts as an empty scroll area and gets its step widget
    the first time it is asked for.  The scroll area also keeps a step with a
    large minimum size from forcing the window to be larger than the screen.
    Index it like a list (``steps[i]`` builds the step); ``built()`` lists the
    steps made so far.
    """

    def __init__(self, window, classes, stack: QStackedWidget):
        self.window, self.classes, self.stack = window, list(classes), stack
        self._steps: list = [None] * len(self.classes)
        self._areas = []
        for _ in self.classes:
            area = QScrollArea()
            area.setWidgetResizable(True)
            area.setFrameShape(QFrame.Shape.NoFrame)
            stack.addWidget(area)
            self._areas.append(area)

    def __len__(self) -> int:
        return len(self.classes)

    def __getitem__(self, i: int):
        if self._steps[i] is None:
            step = self.classes[i](self.window)
            job = getattr(step, "job", None)
            if job is not None:
                # What a step's job wrote (SSIM, pairs, mappings) is the editor's own: once it
                # has ended the watcher takes the folders as they are.
                job.finished.connect(lambda: self.window.watcher.mark_own())
            self._areas[i].setWidget(step)
            self._steps[i] = step
            if self.window.project is not None:
                step.project_changed(self.window.project, self.window.session)
        return self._steps[i]

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def built(self) -> list:
        return [s for s in self._steps if s is not None]

    def is_built(self, i: int) -> bool:
        return self._steps[i] is not None


class Activity:
    """Background work in the status bar: the newest running task, with its progress.

    Several tasks may overlap (a clip decode and a suggestion); each shows until
    it ends, so one finishing never hides another.
    """

    def __init__(self, label: QLabel, bar: QProgressBar):
        self.label, self.bar = label, bar
        self.tasks: dict = {}  # id -> [text, done, total], in start order
        self._next = 0

    def begin(self, text: str) -> int:
        self._next += 1
        self.tasks[self._next] = [text, 0, 0]
        self._show()
        return self._next

    def progress(self, task: int, done: int, total: int) -> None:
        if task in self.tasks:
            self.tasks[task][1:] = [done, total]
            self._show()

    def end(self, task: int) -> None:
        self.tasks.pop(task, None)
        self._show()

    def _show(self) -> None:
        if not self.tasks:
            self.bar.hide()
            self.label.clear()
            return
        text, done, total = self.tasks[max(self.tasks)]
        more = len(self.tasks) - 1
        self.label.setText(text + (f" (+{more} more)" if more else ""))
        self.bar.setRange(0, total)  # 0..0: busy indicator when the total is unknown
        self.bar.setValue(done)
        self.bar.show()


def editor_lock_dir() -> Path:
    """Where the windows' editor locks live (``aamcore.project.lock.hold_editor``): the
    user's runtime folder (``$XDG_RUNTIME_DIR``), else ``~/.cache/curator-gui/locks``;
    never the project, which opening must not change."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and os.path.isdir(runtime):
        return Path(runtime) / "curator-gui"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "curator-gui" / "locks"


class MainWindow(QMainWindow):
    """The curator's window.

    Parameters
    ----------
    settings : QSettings, optional
        Where layout and recent projects are remembered (tests pass a temporary one).
    """

    def __init__(self, settings=None, parent=None):
        super().__init__(parent)
        self.settings = settings if settings is not None else make_settings()
        self.project = None
        self.session = None
        self.frames = None
        self.undo_stack = QtUndoStack(self)
        self.pool = QThreadPool.globalInstance()
        self._workers: set = set()  # keep Python wrappers alive until they finish
        self._long_work: dict = {}  # worker -> label: work started by run_worker (quitting asks)
        self._editor_lock = None  # the open project's editor lock (aamcore.project.lock.hold_editor)
        self.status = None  # readiness.ProjectStatus of the open project (refresh_status)
        self.build_worker = None
        self._status_timer = QTimer(self)
        self._status_timer.setSingleShot(True)
        self._status_timer.setInterval(400)  # a burst of edits refreshes the status once
        self._status_timer.timeout.connect(self.refresh_status)
        self._own_timer = QTimer(self)
        self._own_timer.setSingleShot(True)
        self._own_timer.setInterval(0)
        self._own_timer.timeout.connect(lambda: self.watcher.mark_own())
        # What other processes (the CLI, a batch) change in the open project is shown here too.
        self.watcher = ProjectWatcher(self)
        self.watcher.manifest_changed.connect(self._external_manifest)
        self.watcher.files_changed.connect(self._external_files)
        self.watcher.busy = self._writing
        self._thumb_worker = None
        self._thumb_done = True
        self._last_clip = None
        self.setWindowTitle("AAM Curator")
        screen = self.screen()
        avail = screen.availableGeometry() if screen is not None else None
        self.resize(*initial_window_size(None if avail is None else (avail.width(), avail.height())))

        # -- central: welcome page or the step stack
        self.pages = QStackedWidget()
        self.welcome = WelcomePage()
        self.welcome.newRequested.connect(lambda *_: self.new_project())
        self.welcome.openRequested.connect(self.choose_project)
        self.welcome.recentChosen.connect(self.open_project)
        self.steps_stack = QStackedWidget()
        self.steps = StepStack(self, STEP_CLASSES, self.steps_stack)
        self.pages.addWidget(self.welcome)
        self.pages.addWidget(self.steps_stack)
        self.setCentralWidget(self.pages)

        # -- docks
        self.step_list = QListWidget()
        self.step_list.setObjectName("stepList")
        self.step_list.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self.step_list.setStyleSheet(
            "#stepList { font-size: 14px; border: none; }"
            "#stepList::item { padding: 8px 10px; }"
            "#stepList::item:selected { background: #0a84ff; color: white; border-radius: 4px; }"
        )
        for n, s in enumerate(self.steps.classes, 1):
            item = QListWidgetItem(f"{n}   {s.title}")
            item.setToolTip(s.summary)
            self.step_list.addItem(item)
        self.step_list.setFixedHeight(sum(self.step_list.sizeHintForRow(i) for i in range(len(self.steps))) + 6)
        self.step_list.currentRowChanged.connect(self.show_step)
        self.tree = SubjectTree()
        self.tree.clipClicked.connect(self._goto_clip)
        self.tree.locateRequested.connect(self.locate_clip)
        side = QWidget()
        sl = QVBoxLayout(side)
        sl.setContentsMargins(6, 6, 6, 6)
        wf = QLabel("WORKFLOW")
        wf.setStyleSheet("color: #8e8e93; font-size: 11px; font-weight: 600;")
        pj = QLabel("SUBJECTS AND CLIPS")
        pj.setStyleSheet(wf.styleSheet())
        sl.addWidget(wf)
        sl.addWidget(self.step_list)
        sl.addSpacing(6)
        sl.addWidget(pj)
        sl.addWidget(self.tree, 1)
        st = QLabel("STATUS")
        st.setStyleSheet(wf.styleSheet())
        sl.addSpacing(4)
        sl.addWidget(st)
        # What the workflow has and lacks, per subject: the order of work in one place.
        self.status_panel = QLabel()
        self.status_panel.setObjectName("statusPanel")
        self.status_panel.setWordWrap(True)
        self.status_panel.setTextFormat(Qt.TextFormat.RichText)
        self.status_panel.setAlignment(Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)
        self.status_panel.setStyleSheet("font-size: 12px;")
        # In a scroll area: a long status must not make the window taller than a small screen.
        self.status_area = status_area = QScrollArea()
        status_area.setWidgetResizable(True)
        status_area.setFrameShape(QFrame.Shape.NoFrame)
        status_area.setWidget(self.status_panel)
        status_area.setMinimumHeight(60)
        status_area.setMaximumHeight(STATUS_MAX)
        status_area.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.tree.setMinimumHeight(90)
        sl.addWidget(status_area, 3)  # shares the height with the clip tree, up to its text (_fit_status)
        self.side_dock = QDockWidget("Project", self)
        self.side_dock.setObjectName("projectDock")
        self.side_dock.setWidget(side)
        self.side_dock.setMinimumWidth(210)
        self.addDockWidget(Qt.DockWidgetArea.LeftDockWidgetArea, self.side_dock)
        # The side panel runs the window's whole height; the frame strip spans the editor
        # only (spanning the corner too, it left the Status panel 66 px at 1024x700).
        self.setCorner(Qt.Corner.BottomLeftCorner, Qt.DockWidgetArea.LeftDockWidgetArea)
        self.strip = FrameStrip()
        self.strip.frameClicked.connect(self._goto_index)
        self.strip_dock = QDockWidget("Frames", self)
        self.strip_dock.setObjectName("framesDock")
        self.strip_dock.setWidget(self.strip)
        self.addDockWidget(Qt.DockWidgetArea.BottomDockWidgetArea, self.strip_dock)
        # Every edit of the session, clickable to go back to any point (View > History).
        self.history = QUndoView(self.undo_stack)
        self.history.setEmptyLabel("Project opened")
        self.history_dock = QDockWidget("History", self)
        self.history_dock.setObjectName("historyDock")
        self.history_dock.setWidget(self.history)
        # A tab beside the Project panel: docked on the right it took its width from the
        # editor and squeezed the Model in the loop panel to "Su...", "Predict...".
        self.addDockWidget(Qt.DockWidgetArea.LeftDockWidgetArea, self.history_dock)
        self.tabifyDockWidget(self.side_dock, self.history_dock)
        self.history_dock.hide()
        # Shown from View > History: its tab comes to the front (after Qt has shown it).
        self.history_dock.toggleViewAction().triggered.connect(
            lambda on: on and QTimer.singleShot(0, self.history_dock.raise_))

        # -- status bar
        self.hover_label = QLabel()
        self.frame_status = QLabel()
        self.progress = QProgressBar()
        self.progress.setMaximumWidth(180)
        self.progress.setMaximumHeight(14)
        self.progress.setTextVisible(False)
        self.progress.hide()
        self.progress_label = QLabel()
        self.activity = Activity(self.progress_label, self.progress)
        # Cancels the window's long work (building and tracking); shown while it runs.
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setMaximumHeight(20)
        self.cancel_button.hide()
        self.cancel_button.clicked.connect(self.cancel_long_work)
        sb = self.statusBar()
        sb.addPermanentWidget(self.hover_label)
        sb.addPermanentWidget(self.progress_label)
        sb.addPermanentWidget(self.progress)
        sb.addPermanentWidget(self.cancel_button)
        sb.addPermanentWidget(self.frame_status)
        # A message longer than the room beside the permanent widgets is cut: its whole text
        # is the bar's tooltip while it shows.
        sb.messageChanged.connect(lambda text: sb.setToolTip(text))

        self._build_actions()
        self._restore_layout()
        self._refresh_recent()
        self._set_project_ui(False)

    # ------------------------------------------------------------------ actions and menus
    def _build_actions(self) -> None:
        self.actions: dict = {}
        for b in keymap.BINDINGS:
            a = QAction(b.help, self)
            a.setShortcuts([QKeySequence(k) for k in b.keys])
            a.setShortcutContext(Qt.ShortcutContext.WindowShortcut)
            a.setToolTip(f"{b.help} ({', '.join(b.keys)})")
            a.triggered.connect(lambda checked=False, f=b.func, n=b.name: self._run_binding(n, f))
            self.addAction(a)  # shortcuts work even when the action is in no menu
            self.actions[b.name] = a
        short = {
            "undo": "Undo", "redo": "Redo", "suggest": "Suggest", "accept": "Accept",
            "copy_previous": "Copy previous", "fit_to_face": "Fit", "toggle_help": "Shortcuts",
        }
        for name, text in short.items():
            self.actions[name].setIconText(text)
        self.undo_stack.canUndoChanged.connect(lambda on: self._enable_editor_actions())
        self.undo_stack.canRedoChanged.connect(lambda on: self._enable_editor_actions())
        self.undo_stack.applied.connect(lambda verb, text: self.statusBar().showMessage(f"{verb}: {text}", 6000))
        self.undo_stack.undoTextChanged.connect(lambda t: self.actions["undo"].setText(f"Undo {t}".strip()))
        self.undo_stack.redoTextChanged.connect(lambda t: self.actions["redo"].setText(f"Redo {t}".strip()))

        self.act_new = QAction("New project...", self, shortcut=QKeySequence.StandardKey.New)
        self.act_new.triggered.connect(lambda checked=False: self.new_project())
        self.act_open = QAction("Open project...", self, shortcut=QKeySequence.StandardKey.Open)
        self.act_open.triggered.connect(self.choose_project)
        self.act_import = QAction("Import landmarks...", self, shortcut=QKeySequence("Ctrl+I"))
        self.act_import.setToolTip("Annotations or reference landmarks from a file another tool wrote "
                                   "(.pts, .ljson, dlib XML, track JSON, COCO, CSV)")
        self.act_import.triggered.connect(lambda checked=False: self.import_landmarks())
        self.act_close = QAction("Close project", self)
        self.act_close.triggered.connect(self.close_project)
        # Spelled out: StandardKey.Quit is empty on some platforms (offscreen, plain X11).
        self.act_quit = QAction("Quit", self, shortcut=QKeySequence("Ctrl+Q"))
        self.act_quit.triggered.connect(self.close)

        m = self.menuBar()
        f = m.addMenu("&File")
        f.addAction(self.act_new)
        f.addAction(self.act_open)
        self.recent_menu = f.addMenu("Open recent")
        f.addSeparator()
        f.addAction(self.act_import)
        f.addSeparator()
        f.addAction(self.act_close)
        f.addSeparator()
        f.addAction(self.act_quit)
        e = m.addMenu("&Edit")
        for n in ("undo", "redo", None, "suggest", "accept", "copy_previous", "delete_annotation", None,
                  "nudge_left", "nudge_right", "nudge_up", "nudge_down", None, "select_all", "clear_selection"):
            e.addSeparator() if n is None else e.addAction(self.actions[n])
        g = m.addMenu("&Go")
        for n in ("next_frame", "previous_frame", "next_frame_10", "previous_frame_10", "next_unannotated", None,
                  "first_frame", "last_frame", "next_clip", "previous_clip"):
            g.addSeparator() if n is None else g.addAction(self.actions[n])
        v = m.addMenu("&View")
        for n in ("fit_to_face", "zoom_in", "zoom_out"):
            v.addAction(self.actions[n])
        v.addSeparator()
        v.addAction(self.side_dock.toggleViewAction())
        v.addAction(self.strip_dock.toggleViewAction())
        v.addAction(self.history_dock.toggleViewAction())
        pm = m.addMenu("&Project")
        self.act_build = QAction(BUILD + "...", self, shortcut=QKeySequence("Ctrl+B"))
        self.act_build.setIconText(BUILD)
        self.act_build.triggered.connect(lambda checked=False: self.build_and_track())
        pm.addAction(self.act_build)
        s = m.addMenu("&Steps")
        self.step_actions = []
        for n, step in enumerate(self.steps.classes, 1):
            a = QAction(f"{n}  {step.title}", self, shortcut=QKeySequence(f"Ctrl+{n}"))
            a.triggered.connect(lambda checked=False, i=n - 1: self.show_step(i))
            s.addAction(a)
            self.step_actions.append(a)
        h = m.addMenu("&Help")
        h.addAction(self.actions["toggle_help"])
        self.act_guide = QAction("User guide", self)
        self.act_guide.triggered.connect(lambda checked=False: self.open_user_guide())
        h.addAction(self.act_guide)
        h.addSeparator()
        self.act_about = QAction("About AAM Curator", self)
        self.act_about.triggered.connect(lambda checked=False: show_info(self, about_text(), "About AAM Curator"))
        h.addAction(self.act_about)

        tb = QToolBar("Main", self)
        tb.setObjectName("mainToolbar")
        tb.setMovable(False)
        tb.setToolButtonStyle(Qt.ToolButtonStyle.ToolButtonTextOnly)
        tb.setIconSize(QSize(16, 16))
        tb.addAction(self.act_open)
        tb.addSeparator()
        for n in ("undo", "redo", None, "suggest", "accept", "copy_previous", None, "fit_to_face", "toggle_help"):
            tb.addSeparator() if n is None else tb.addAction(self.actions[n])
        self.addToolBar(tb)
        self.toolbar = tb
        self.act_open.setIconText("Open")

    def _run_binding(self, name: str, func) -> None:
        if self.session is None:
            return
        if name == "clear_selection":
            # Esc first cancels a drag in progress, then closes the help, then clears the selection.
            view = self.steps[0].view
            if view is not None and view.cancel_gesture():
                return
            if self._help_visible():
                self.steps[0].help.hide()
                return
        try:
            func(self.session)
        except AamError as e:
            self.show_error(e)

    def open_user_guide(self) -> Path | None:
        """Help > User guide: docs/GUI.md in the reader the system has for it (None: not found)."""
        guide = USER_GUIDE
        if not guide.is_file():
            show_info(self, "The user guide is docs/GUI.md in the tool's source repository "
                            "(it is not installed with the package).", "User guide")
            return None
        QDesktopServices.openUrl(QUrl.fromLocalFile(str(guide)))
        return guide

    def _help_visible(self) -> bool:
        return self.steps[0].help.isVisible()

    # ------------------------------------------------------------------ projects
    def choose_project(self) -> None:
        d = QFileDialog.getExistingDirectory(self, "Open project folder")
        if d:
            self.open_project(d)

    def open_project(self, folder) -> bool:
        """Open the project in ``folder``; errors appear as a dialog. Returns success."""
        try:
            project = Project.open(folder)
        except AamError as e:
            self.show_error(e)
            return False
        ok, lock = self._editor_lock_for(project.root)
        if not ok:
            return False
        self._install_project(project, lock)
        return True

    def _editor_lock_for(self, root):
        """``(open it?, lock)``: the project's editor lock, taken for this window.

        If another window holds it, the user is asked first (each window keeps its own
        undo history over the same files: one can undo over the other's edits); the lock
        is then None.  This window's own project keeps its lock.
        """
        if self.project is not None and os.path.realpath(self.project.root) == os.path.realpath(root):
            return True, self._editor_lock
        lock = hold_editor(root, editor_lock_dir())
        if lock is not None:
            return True, lock
        info = editor_owner(root, editor_lock_dir()) or {}
        who = f" (PID {info['pid']}, since {info.get('since', '?')})" if isinstance(info.get("pid"), int) else ""
        yes = ask(self, f"{root} is open in another AAM Curator window{who}.\n\nEach window has its own undo "
                  "history: one can undo over the other's edits. Open it here as well?",
                  yes="Open it here too", no="Cancel", title="Open in two windows?")
        return bool(yes), None

    def _install_project(self, project, lock=None) -> None:
        keep = lock is not None and lock is self._editor_lock
        self.close_project(keep_editor_lock=keep)
        # A project just created here (File > New project): no one else can hold it yet.
        self._editor_lock = lock if lock is not None else hold_editor(project.root, editor_lock_dir())
        self.project = project
        self.frames = FrameCache(project)
        self.undo_stack.clear()
        self.session = EditorSession(project, undo_stack=self.undo_stack, suggester=self._suggest)
        if self._missing_filter not in ERROR_FILTERS:
            ERROR_FILTERS.append(self._missing_filter)
        ev = self.session.events
        ev.frame_changed.connect(self._on_frame_changed)
        ev.message.connect(lambda text: self.statusBar().showMessage(text, 5000))
        ev.error.connect(lambda e: QTimer.singleShot(0, lambda: self._frame_error(e)))
        ev.suggestion_busy.connect(self._on_suggest_busy)
        self.session.store.listeners.append(self._on_annotation_changed)
        # Clips whose video cannot be used: not found, or another file than the clip was
        # added with (replaced, truncated, not a video). One message, a mark in the tree,
        # Locate file... for both; the rest of the project works meanwhile.
        changed = actions.changed_clips(project)
        self.changed_clips = {(s, c) for s, c, _ in changed}
        self.missing_clips = {(s, c): p for s, c, p in actions.missing_clips(project) + changed}
        self.tree.missing = set(self.missing_clips) - self.changed_clips
        self.tree.changed = set(self.changed_clips)
        self.tree.set_project(project, self.session.store)
        # What the project has is known before the steps hear of it: the step shown acts on
        # it at once (the Correspondences step, shown while a new project opened, computed
        # SSIM with no annotations and showed the library's refusal in a dialog).
        self.status = project_status(project, track_of=self.session.store.track)
        for step in self.steps.built():
            step.project_changed(project, self.session)
        self._show_status()  # read just above
        self._set_project_ui(True)
        # The folder too when it is not the project's name (a copy: "projB" showed "projA").
        name = project.name if project.name == project.root.name else f"{project.name} ({project.root.name})"
        self.setWindowTitle(f"{name} - AAM Curator")
        add_recent_project(self.settings, project.root)
        self._refresh_recent()
        if self.missing_clips:
            self._report_missing()
        self.session.goto(self._start_frame(project))
        self._enable_editor_actions()
        self.watcher.watch(project)
        if not self.missing_clips:
            self.statusBar().showMessage(f"Opened {project.root}", 5000)

    def _start_frame(self, project) -> FrameKey:
        """The frame shown on opening: the last one shown, else the source's first annotated frame."""
        k = last_frame(self.settings, project.root)
        if k is not None:
            try:
                project.clip(k[0], k[1])
                return FrameKey(*k)
            except AamError:
                pass
        has_source = any(s.role == "source" for s in project.subjects.values())
        subject = project.source if has_source else next(iter(project.subjects))
        ann = project.annotated_frames(subject)
        if ann:
            return FrameKey(subject, *ann[0])
        return FrameKey(subject, project.clip_names(subject)[0], 0)

    def close_project(self, keep_editor_lock: bool = False) -> None:
        """Close the open project (everything is saved already).

        ``keep_editor_lock``: the same project opens again at once (its editor lock stays
        this window's)."""
        if not keep_editor_lock and self._editor_lock is not None:
            self._editor_lock.release()
            self._editor_lock = None
        if self.project is None:
            return
        self.watcher.watch(None)
        self._cancel_thumbnails()
        self._save_layout()
        for step in self.steps.built():
            step.project_changed(None, None)
        self.undo_stack.clear()
        if self.frames is not None:
            self.frames.close()
        self.project = self.session = self.frames = None
        self.missing_clips = {}
        self.changed_clips = set()
        if self._missing_filter in ERROR_FILTERS:
            ERROR_FILTERS.remove(self._missing_filter)
        self.status = None
        self.status_panel.clear()
        self.frame_status.clear()  # it named the closed project's frame
        self.hover_label.clear()
        self._last_clip = None
        self.tree.set_project(None, None)
        self.strip.strip_model.set_clip(None, None, [])
        # Thumbnails are keyed by (subject, clip): another project may use the same names.
        self.strip.strip_model.thumbs.clear()
        self._set_project_ui(False)
        self.setWindowTitle("AAM Curator")

    def new_project(self, dlg: NewProjectDialog | None = None) -> None:
        """File > New project: the form, then ``Project.create`` off the UI thread.

        If the library refuses the project (a file that is no video, a folder that holds a
        project already), the form comes back as it was filled in, the reason under it: the
        user corrects one field instead of starting again.
        """
        dlg = dlg if dlg is not None else NewProjectDialog(self)
        if dlg.exec():
            self.create_project(**dlg.values(), on_error=lambda e: self._creation_failed(dlg, e))

    def _creation_failed(self, dlg: NewProjectDialog, error) -> None:
        if isinstance(error, Cancelled):
            return
        dlg.error.setText(gui_terms(str(error)))
        QTimer.singleShot(0, lambda: self.new_project(dlg))

    def create_project(self, root, source, target, link=False, on_error=None) -> Worker:
        """Run ``Project.create`` off the UI thread, then open the new project.

        ``on_error(exception)`` instead of the error dialog, when given.
        """
        w = Worker(Project.create, root, source, target, link=link, with_progress=True)
        self.run_worker(w, "Creating project", on_result=self._install_project, on_error=on_error)
        return w

    # ------------------------------------------------------------------ workers
    def run_worker(self, worker: Worker, label: str, on_result=None, on_error=None) -> Worker:
        """Start a :class:`Worker` with progress in the status bar and errors in a dialog
        (or given to ``on_error``)."""
        self._workers.add(worker)
        self._long_work[worker] = label
        task = self.activity.begin(label)

        def done():
            self._workers.discard(worker)
            self._long_work.pop(worker, None)
            self.activity.end(task)
            self.cancel_button.setVisible(bool(self._long_work))

        def error(e):
            if isinstance(e, Cancelled):  # the user asked for it: a line, not a dialog
                self.statusBar().showMessage(f"{label}: cancelled", 5000)
            if on_error is not None:
                on_error(e)
            elif not isinstance(e, Cancelled):
                self.show_error(e)

        self.cancel_button.setEnabled(True)
        self.cancel_button.setVisible(True)
        worker.signals.progress.connect(lambda d, t: self.activity.progress(task, d, t))
        if on_result is not None:
            worker.signals.result.connect(on_result)
        worker.signals.error.connect(error)
        worker.signals.finished.connect(done)
        start(worker, self.pool)
        return worker

    def _suggest(self, key, done) -> None:
        """The session's suggester: ``aamcore.steps.landmarks.suggest_landmarks`` on a pool thread."""
        frame = self.frames.peek(key)  # when cached, saves the library a decode
        w = Worker(suggest_landmarks, self.project, key.subject, key.clip, key.index, image=frame)
        self._workers.add(w)
        task = self.activity.begin(f"Suggesting landmarks for {key.clip}:{key.index}")
        w.signals.result.connect(lambda s: done(key, s))
        w.signals.error.connect(lambda e: done(key, e))
        w.signals.finished.connect(lambda: (self._workers.discard(w), self.activity.end(task)))
        start(w, self.pool)

    def _on_suggest_busy(self, busy: bool) -> None:
        self._enable_editor_actions()

    # ------------------------------------------------------------------ frames
    def frame_for(self, key):
        """The decoded frame ``key`` (from the cache; decoded on a miss), and prefetch its neighbours."""
        frame = self.frames.get(key)
        self._prefetch(key)
        return frame

    def _prefetch(self, key) -> None:
        # The clip decode (thumbnails) fills the cache; this covers frames it has not reached yet.
        n = self.project.clip(key[0], key[1]).n_frames
        todo = [FrameKey(key[0], key[1], i) for i in range(key[2] - PREFETCH, key[2] + PREFETCH + 1)
                if 0 <= i < n and i != key[2] and (key[0], key[1], i) not in self.frames]
        if not todo or (self._thumb_worker is not None and not self._thumb_done):
            return
        cache = self.frames

        def fetch():
            for k in todo:
                cache.get(k)

        w = Worker(fetch)
        self._workers.add(w)
        w.signals.finished.connect(lambda: self._workers.discard(w))
        w.signals.error.connect(lambda e: None)  # a bad frame shows its error when it is displayed
        start(w, self.pool)

    def _on_frame_changed(self, key) -> None:
        clip = (key.subject, key.clip)
        if clip != self._last_clip:
            self._last_clip = clip
            self.strip.strip_model.set_clip(key.subject, key.clip, self.session.store.states(*clip))
            self.tree.show_clip(*clip)
            if not self.strip.strip_model.has_thumbnails(*clip):
                self._start_thumbnails(*clip)
        self.strip.show_frame(key.index)
        self.hover_label.clear()  # the point under the cursor belongs to the previous frame
        n = self.project.clip(key.subject, key.clip).n_frames
        self.frame_status.setText(f"{key.subject}  {key.clip}:{key.index}  of {n} frames")
        set_last_frame(self.settings, self.project.root, key)

    def _start_thumbnails(self, subject, clip) -> None:
        self._cancel_thumbnails()
        if (subject, clip) in self.missing_clips:
            return  # nothing to decode: the one message was shown on opening
        w = ThumbnailWorker(self.project, self.frames, subject, clip)
        self._thumb_worker, self._thumb_done = w, False
        # A cancelled decode (another clip, another project) may still deliver a few frames: drop them.
        w.signals.thumbnails.connect(
            lambda *a, w=w: self.strip.strip_model.set_thumbnails(*a) if self._thumb_worker is w else None)
        task = self.activity.begin(f"Decoding {clip}")

        def progress(d, t):
            self.activity.progress(task, d, t)

        def finished(*_):
            self.activity.end(task)
            if self._thumb_worker is w:
                self._thumb_done = True

        w.signals.progress.connect(progress)
        w.signals.finished.connect(finished)
        w.signals.error.connect(self.show_error)
        self._workers.add(w)
        w.signals.finished.connect(lambda *_: self._workers.discard(w))
        self.pool.start(w)

    def _cancel_thumbnails(self) -> None:
        if self._thumb_worker is not None:
            self._thumb_worker.cancel()
            self._thumb_worker = None

    def _on_annotation_changed(self, key) -> None:
        if (key.subject, key.clip) == (self.strip.strip_model.subject, self.strip.strip_model.clip):
            self.strip.strip_model.set_state(key.index, self.session.store.state(key))
        self.tree.refresh_counts(self.project, self.session.store, key.subject, key.clip)
        self._status_timer.start()
        # The editor's own save, not a change from outside: said to the watcher once per burst
        # (an import or its undo saves every frame; the watcher only looks after its settle time).
        self._own_timer.start()

    # ------------------------------------------------------------------ missing videos
    missing_clips: dict = {}  # (subject, clip) -> path: the video is not found, or changed
    changed_clips: set = set()  # those of them whose file is there but is another one

    def _video_problem(self, subject: str, clip: str) -> str:
        """One line on a clip whose video cannot be used, with the way out."""
        if (subject, clip) in self.changed_clips:
            return (f"{subject}/{clip}: the video file changed since the clip was added "
                    "(right-click the clip: Locate file...)")
        return f"{subject}/{clip}: the video file is missing (right-click the clip: Locate file...)"

    def _missing_filter(self, error) -> bool:
        """An error about a video already reported missing: a status line, not a dialog (errors.FILTERS)."""
        text = str(error)
        for (s, c), p in self.missing_clips.items():
            if str(p) in text or f"{s}/{c}" in text:
                self.statusBar().showMessage(self._video_problem(s, c), 8000)
                return True
        return False

    def _report_missing(self) -> None:
        """One message for all missing or changed videos (not one per frame change)."""
        parts = []
        missing = {k: p for k, p in self.missing_clips.items() if k not in self.changed_clips}
        if missing:
            n = len(missing)
            names = "\n".join(f"  {s}/{c}: {p}" for (s, c), p in missing.items())
            parts.append(f"{n} video file{'s are' if n > 1 else ' is'} missing:\n{names}\n\n"
                         "Their clips are marked \"missing\" in Subjects and clips.")
        if self.changed_clips:
            n = len(self.changed_clips)
            names = "\n".join(f"  {s}/{c}: {p}" for (s, c), p in self.missing_clips.items()
                               if (s, c) in self.changed_clips)
            since = "their clips were" if n > 1 else "its clip was"
            parts.append(f"{n} video file{'s' if n > 1 else ''} changed since {since} "
                         f"added (another file, or one that cannot be read):\n{names}\n\n"
                         "Their clips are marked \"changed\"; their tracks and what was made from them are not "
                         "used. Locate file... on the original video brings everything back; on the new one it "
                         "accepts it (what the old one made is removed, annotations are kept).")
        show_message(self, "\n\n".join(parts) + "\n\nRight-click a clip and choose Locate file...; "
                     "everything else works meanwhile.", title="Videos to locate")

    def _frame_error(self, error) -> None:
        key = self.session.key if self.session is not None else None
        if key is not None and (key.subject, key.clip) in self.missing_clips:
            # Already reported once: a line, not another dialog on every frame change.
            self.statusBar().showMessage(self._video_problem(key.subject, key.clip), 8000)
            return
        self.show_error(error)

    def locate_clip(self, subject: str, clip: str, path=None) -> bool:
        """Point a clip at its video file again ("Locate file..."); returns success."""
        if self.project is None:
            return False
        if path is None:
            path, _ = QFileDialog.getOpenFileName(
                self, f"Locate the video of {subject}/{clip}", str(self.project.root),
                VIDEO_FILTER)
            if not path:
                return False
        try:
            out = actions.locate_clip(self.project, subject, clip, path)
        except AamError as e:
            self.show_error(e)
            return False
        self.missing_clips.pop((subject, clip), None)
        self.changed_clips.discard((subject, clip))
        self.tree.missing = set(self.missing_clips) - self.changed_clips
        self.tree.changed = set(self.changed_clips)
        # The clip's reader was opened on the missing file: start from fresh readers and thumbnails.
        self._cancel_thumbnails()
        self.frames.close()
        self.strip.strip_model.thumbs.pop((subject, clip), None)
        self._last_clip = None
        note = ("" if out["same"] else
                f" (another file: {len(out['removed'])} derived files removed; build and track again)")
        self.refresh_project_state()
        key = self.session.key if self.session is not None else None
        if key is not None and (key.subject, key.clip) == (subject, clip):
            # The frame on screen is of that clip: shown again from the video found (it stayed
            # black, and the strip without its thumbnails and scores, until another click).
            self.session.events.frame_changed.emit(key)
        self.statusBar().showMessage(f"{subject}/{clip} found at {path}{note}", 8000)
        return True

    # ------------------------------------------------------------------ what the steps need
    def refresh_status(self):
        """Re-read what the project has (annotations, models, tracks, pairs, mappings) and tell the steps.

        Cheap (file listings, cached tracks, a few annotation files): called on
        opening, after edits (debounced), after building / tracking, and by steps
        that change pairs or mappings.
        """
        self._status_timer.stop()
        if self.project is None:
            return None
        self.status = project_status(self.project, track_of=self.session.store.track)
        return self._show_status()

    def _fit_status(self) -> None:
        """The status panel as tall as its text (up to ``STATUS_MAX``) where the height allows,
        taken from the clip list, which scrolls anyway: at 1024x700 the panel got 66 px and
        hid the target's lines, the pairs and the mappings below its fold."""
        width = max(self.status_area.viewport().width(), 120)
        need = self.status_panel.heightForWidth(width) + 4
        # Not a minimum (the window could not be made as small as a small screen then): the
        # panel takes three parts of the height it shares with the list, to at most its text.
        self.status_area.setMaximumHeight(max(60, min(need, STATUS_MAX)))

    def resizeEvent(self, event) -> None:
        super().resizeEvent(event)
        if self.status is not None:
            self._fit_status()  # the text wraps to another height at another width

    def _show_status(self):
        """Show ``self.status`` in the side panel and the build action, and tell the steps."""
        self.status_panel.setText(status_html(self.status))
        self._fit_status()
        why = build_blocker(self.status)
        self.act_build.setEnabled(why is None and self.build_worker is None)
        self.act_build.setToolTip(why or BUILD_HELP)
        for step in self.steps.built():
            step.status_changed(self.status)
        return self.status

    def build_and_track(self, force: bool | None = None) -> Worker | None:
        """Build the models and track the clips (only what is out of date), progress in the status bar."""
        if self.project is None or self.build_worker is not None:
            return None
        status = self.refresh_status()
        why = build_blocker(status)
        if why:
            self.show_error(AamError(why))
            return None
        if force is None:  # everything up to date: the action means "do it again"
            force = all(s.model and not s.model_stale and s.all_tracked for s in status.subjects)
        w = Worker(actions.build_and_track, self.project, force=force, with_progress=True)
        self.build_worker = w
        self.act_build.setEnabled(False)

        def over():
            self.build_worker = None
            self.refresh_project_state()
            self.refresh_status()

        def result(out):
            self.statusBar().showMessage(actions.summary(out), 15000)

        w.signals.finished.connect(over)
        self.run_worker(w, "Building models and tracking clips", on_result=result)
        for step in self.steps.built():
            step.status_changed(self.status)
        return w

    def cancel_long_work(self) -> None:
        for w in list(self._long_work):
            w.cancel()
        self.cancel_button.setEnabled(False)

    def import_landmarks(self, path=None):
        """File > Import landmarks...: choose a file, then where it goes (``ImportLandmarksDialog``).

        Returns the dialog (shown window-modal; None when no file was chosen or it is no
        landmark file, which is said in a dialog)."""
        from curator_gui.import_dialog import LANDMARK_FILTER, ImportLandmarksDialog

        if self.project is None:
            return None
        if path is None:
            path, _ = QFileDialog.getOpenFileName(self, "Import landmarks", "", LANDMARK_FILTER)
            if not path:
                return None
        try:
            dialog = ImportLandmarksDialog(self.project, path, self.session.key, run=self._import_file, parent=self)
        except AamError as e:
            self.show_error(e)
            return None
        self.import_dialog = dialog
        dialog.open()
        return dialog

    def _import_file(self, values: dict) -> str | None:
        """Run one import from the dialog; the reason it was refused, or None."""
        v = dict(values)
        subject, clip = v["subject"], v["clip"]
        # Entries in order (no frame numbers): the frames must name them all.
        fmt, numbered = v.pop("format"), v.pop("numbered", False)
        whole = fmt != "track_json" and not numbered
        if whole and not v["frames"]:
            return f"Say which frames of {clip} the file's entries are for (Frames: e.g. 0,12,40)"
        try:
            if not v["reference"]:
                # Frames annotated already (perhaps corrected by hand): replaced only if the user says so.
                frames, _, _ = read_import(self.project, subject, clip, v["path"], frames=v["frames"],
                                           check_checksum=v["check_checksum"])
                mine = sorted(set(frames) & set(self.project.annotated_indices(subject, clip)))
                if mine:
                    listed = ", ".join(map(str, mine[:12])) + (", ..." if len(mine) > 12 else "")
                    are, theirs = ("is", "its annotation") if len(mine) == 1 else ("are", "their annotations")
                    text = (f"{len(mine)} of the {len(frames)} frames {are} annotated already ({clip}: {listed}).\n\n"
                            f"Replace {theirs} with the file's points?")
                    if not ask(self, text, yes="Replace them", no="Cancel" if whole else "Keep mine",
                               title="Replace annotations?"):
                        if whole:  # a file of entries in order cannot lose some of them
                            return "Not imported: its frames are annotated already"
                        others = sorted(set(frames) - set(mine))
                        if not others:
                            return "Nothing to import: every one of these frames is annotated already"
                        v["frames"] = ",".join(map(str, others))
            done = self.session.import_landmarks(v.pop("subject"), v.pop("clip"), v.pop("path"), **v)
        except (AamError, OSError) as e:
            return gui_terms(str(e))
        what = "reference landmarks" if values["reference"] else "annotations"
        note = ""
        if done.skipped:
            note = (f"; left out {len(done.skipped)} frames where the face leaves the image: "
                    f"{', '.join(map(str, done.skipped))}")
        self.refresh_project_state()
        self.statusBar().showMessage(f"Imported {len(done.frames)} frames of {what} into {subject}/{clip}{note}",
                                     10000)
        return None

    def refresh_project_state(self) -> None:
        """Re-read annotations and tracks from disk and redraw the browser and the frame.

        For steps (and anything else) that change the project's files outside the
        editor, e.g. after ``aamcore track`` wrote new tracks.
        """
        if self.session is None:
            return
        store = self.session.store
        store.forget()
        m = self.strip.strip_model
        if m.subject is not None:
            m.set_clip(m.subject, m.clip, store.states(m.subject, m.clip))
        self.tree.refresh_counts(self.project, store)
        if self.session.key is not None:
            self.session.goto(self.session.key)
            self.strip.show_frame(self.session.key.index)
        self.refresh_status()
        self.watcher.mark_own()

    def _external_files(self) -> None:
        """Annotations, tracks, models or mappings changed on disk by another process."""
        self.refresh_project_state()
        self.statusBar().showMessage("Reloaded what another program changed in the project", 5000)

    def _external_manifest(self) -> None:
        """Another process changed project.json (a clip added, a reference set): show it."""
        if self.session is None:
            return
        self.tree.set_project(self.project, self.session.store)
        self.refresh_project_state()
        self.statusBar().showMessage("project.json changed in another program: reloaded", 5000)

    def _goto_clip(self, subject, clip) -> None:
        if self.session is not None:
            ann = self.session.store.annotated_indices(subject, clip)
            self.session.goto(FrameKey(subject, clip, ann[0] if ann else 0))

    def _goto_index(self, index: int) -> None:
        if self.session is not None and self.session.key is not None:
            self.session.goto(self.session.key._replace(index=index))

    # ------------------------------------------------------------------ steps, status, errors
    def show_step(self, i: int) -> None:
        if not 0 <= i < len(self.steps):
            return
        old = self.current_step()
        step = self.steps[i]  # built on first use
        if old is not step:
            if old is not None:
                old.deactivated()
            self.steps_stack.setCurrentIndex(i)
        if self.step_list.currentRow() != i:
            self.step_list.setCurrentRow(i)
        self.strip_dock.setVisible(step.uses_frame_strip and self.project is not None)
        self._enable_editor_actions()
        step.activated()

    def current_step(self):
        i = self.steps_stack.currentIndex()
        return self.steps[i] if 0 <= i < len(self.steps) else None

    def show_point_hover(self, index: int) -> None:
        s = self.session
        if index < 0 or s is None or s.doc.points is None:
            self.hover_label.clear()
            return
        x, y = s.doc.points[index]
        self.hover_label.setText(f"Point {s.point_label(index)}  at ({x:.1f}, {y:.1f})")

    def show_error(self, error) -> None:
        show_error(self, error)

    def _enable_editor_actions(self) -> None:
        """Editor keys act only with a project open and a step that uses them (no hidden edits).

        Undo and redo act in every step: the window has one history (pairs accepted in the
        Correspondences step are on it too), and the Edit menu named the step's last change
        while refusing to undo it.
        """
        step = self.current_step()
        on = self.project is not None and step is not None and step.uses_editor_keys
        for a in self.actions.values():
            a.setEnabled(on)
        if on:
            self.actions["suggest"].setEnabled(not self.session.busy_suggesting)
        if not shiboken6.isValid(self.undo_stack):  # the window is being destroyed: its stack went first
            return
        self.actions["undo"].setEnabled(self.project is not None and self.undo_stack.canUndo())
        self.actions["redo"].setEnabled(self.project is not None and self.undo_stack.canRedo())

    def _set_project_ui(self, on: bool) -> None:
        self.pages.setCurrentIndex(1 if on else 0)
        for a in self.step_actions:
            a.setEnabled(on)
        self.act_close.setEnabled(on)
        self.act_import.setEnabled(on)
        self.side_dock.setVisible(on)
        self.strip_dock.setVisible(on)
        self.toolbar.setVisible(on)  # the welcome page has its own buttons
        if on:
            self.show_step(max(self.steps_stack.currentIndex(), 0))
        else:
            self._enable_editor_actions()

    def _refresh_recent(self) -> None:
        items = recent_projects(self.settings)
        self.recent_menu.clear()
        for p in items:
            a = self.recent_menu.addAction(p)
            a.triggered.connect(lambda checked=False, p=p: self.open_project(p))
        self.recent_menu.setEnabled(bool(items))
        self.welcome.set_recent(items)

    # ------------------------------------------------------------------ layout memory
    def _restore_layout(self) -> None:
        g = self.settings.value("window/geometry")
        if isinstance(g, QByteArray) and not g.isEmpty():
            self.restoreGeometry(g)
        st = self.settings.value("window/state")
        if isinstance(st, QByteArray) and not st.isEmpty():
            self.restoreState(st)
        keys = [s.key for s in self.steps.classes]
        step = self.settings.value("window/step", "landmarks")
        self.steps_stack.setCurrentIndex(keys.index(step) if step in keys else 0)
        self.step_list.setCurrentRow(self.steps_stack.currentIndex())

    def _save_layout(self) -> None:
        self.settings.setValue("window/geometry", self.saveGeometry())
        self.settings.setValue("window/state", self.saveState())
        self.settings.setValue("window/step", self.current_step().key)
        self.settings.sync()

    # ------------------------------------------------------------------ quitting
    def _writing(self) -> bool:
        """The editor's own work is writing into the project (the watcher waits for it)."""
        loop = self.steps[0].loop if self.steps.is_built(0) else None
        return bool(self.running_work()) or (loop is not None and loop.running)

    def running_work(self) -> list:
        """Labels of the long work still running (training, building, exporting...)."""
        labels = list(self._long_work.values())
        loop = self.steps[0].loop if self.steps.is_built(0) else None
        if loop is not None and loop.running:  # the annotation loop's rebuild, in a child process
            labels.append(f"Rebuilding {loop.subject}'s model and re-tracking")
        for step in self.steps.built():
            job = getattr(step, "job", None)
            if job is not None and job.busy:
                labels.append(job.label.text() or step.title)
        return labels

    def cancel_work(self, timeout_s: float = 20.0) -> bool:
        """Cancel every job and background task, and wait (events flowing) until they stop.

        Cancelling makes the work's next progress call raise ``Cancelled``; the
        results and errors then arrive while the project is still open, so no slot
        runs against a closed project.  Returns False if something outlived ``timeout_s``.
        """
        import time

        from PySide6.QtWidgets import QApplication

        for step in self.steps.built():
            job = getattr(step, "job", None)
            if job is not None and job.busy:
                job.cancel()
            bg = getattr(step, "bg", None)
            if bg is not None:
                bg.forget()
        for w in list(self._long_work):
            w.cancel()
        if self.steps.is_built(0):
            self.steps[0].loop.cancel()
        self._cancel_thumbnails()
        deadline = time.monotonic() + timeout_s
        while self.pool.activeThreadCount() > 0 and time.monotonic() < deadline:
            QApplication.processEvents()
            time.sleep(0.01)
        QApplication.processEvents()  # the last queued results and "finished" signals
        return self.pool.activeThreadCount() == 0

    def closeEvent(self, event) -> None:
        work = self.running_work()
        if work:
            text = (f"{'; '.join(dict.fromkeys(work))}: still running.\n\nStop it and quit? "
                    "Everything finished so far is saved.")
            # The work may end while the question is up: then it closes, and the quit goes on.
            still = lambda: bool(self.running_work())  # noqa: E731
            if ask(self, text, yes="Stop and quit", no="Keep working", still=still, title="Quit?") is False:
                event.ignore()
                return
        self.cancel_work()
        self._save_layout()
        self.close_project()
        self.pool.waitForDone(3000)  # let workers finish before the project's files go away
        super().closeEvent(event)
