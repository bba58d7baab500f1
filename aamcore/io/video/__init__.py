"""aamcore.io.video: reading and writing video (PyAV, FFmpeg's libraries)."""

#: File name endings of video files, for file dialogs and folder scans: phone and webcam
#: files (.mp4 .m4v .mov .3gp), web (.webm .mkv .flv), broadcast and camcorder
#: (.mpg .mpeg .ts .mts .m2ts .mxf), older containers (.avi .wmv .ogv).  FFmpeg reads
#: more than these; any other file can still be chosen (the GUI's "All files").
VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".3gp", ".webm", ".mkv", ".flv", ".mpg", ".mpeg", ".ts", ".mts",
                  ".m2ts", ".mxf", ".avi", ".wmv", ".ogv")
