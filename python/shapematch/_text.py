"""Text helpers the library and the command line share."""


def one_line(msg: object) -> str:
    """A message on one line: library messages (gemmi's, MDAnalysis's) can span several, and
    the command line prints one."""
    return " ".join(str(msg).split())
