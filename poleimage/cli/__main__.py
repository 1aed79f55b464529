"""``python -m poleimage.cli``: the science's commands alone."""

from poleimage.cli import app

app()
