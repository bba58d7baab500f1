"""The source clip's sound in the Preview, in step with the frames (QtMultimedia when it is there).

A lip-sync tool needs the sound.  ``QMediaPlayer`` + ``QAudioOutput`` come with
QtMultimedia, which is in the ``PySide6-Addons`` wheel, not in
``PySide6-Essentials`` (the ``gui`` extra).  Without it, or without an audio
device, :class:`ClipAudio` does nothing and :attr:`ClipAudio.note` says why and
what to install, and the Preview shows that note; frames then play on the timer.
"""

from __future__ import annotations

from pathlib import Path


def _multimedia():
    """``(QMediaPlayer, QAudioOutput)`` or the reason they are not available."""
    try:
        from PySide6.QtMultimedia import QAudioOutput, QMediaPlayer
    except ImportError:
        return None, ("No sound: QtMultimedia is not installed (it comes with PySide6-Addons: "
                      "pip install PySide6-Addons)")
    return (QMediaPlayer, QAudioOutput), ""


class ClipAudio:
    """Plays one clip's audio track from a given time; the Preview's clock while it plays.

    Attributes
    ----------
    available : bool
        Whether sound can be played at all here.
    note : str
        Why not (shown in the Preview), or a remark about the clip (no audio track).
    """

    def __init__(self, parent=None):
        classes, self.note = _multimedia()
        self._unavailable = self.note  # why no sound can play here at all
        self.available = classes is not None
        self.player = self.output = None
        self.path = None
        if self.available:
            player_cls, output_cls = classes
            self.output = output_cls(parent)
            self.player = player_cls(parent)
            self.player.setAudioOutput(self.output)

    def set_clip(self, path, has_audio: bool = True) -> None:
        """The clip whose sound plays (``has_audio`` from the project's probe of it)."""
        self.stop()
        self.path = Path(path) if path is not None else None
        # A clip without sound says so first: installing QtMultimedia would not help it.
        silent = not has_audio and path is not None
        self.note = "This clip has no sound track: the preview and its export are silent." if silent \
            else self._unavailable
        if not self.available:
            return
        from PySide6.QtCore import QUrl

        self.player.setSource(QUrl.fromLocalFile(str(self.path)) if self.path is not None else QUrl())

    def play_from(self, seconds: float) -> None:
        if not self.available or self.path is None:
            return
        self.player.setPosition(int(round(seconds * 1000)))
        self.player.play()

    def seek(self, seconds: float) -> None:
        if self.available and self.playing:
            self.player.setPosition(int(round(seconds * 1000)))

    def stop(self) -> None:
        if self.available:
            self.player.pause()

    @property
    def playing(self) -> bool:
        if not self.available:
            return False
        from PySide6.QtMultimedia import QMediaPlayer

        return self.player.playbackState() == QMediaPlayer.PlaybackState.PlayingState

    def position(self) -> float | None:
        """Seconds played, when the sound is the clock (playing); else None."""
        if not self.playing:
            return None
        return self.player.position() / 1000.0
