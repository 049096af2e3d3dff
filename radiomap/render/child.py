"""``python -m radiomap.render.child``: the render child process of :func:`radiomap.render.offscreen.run_render`.

It reads one render request (``.npz``, no pickle) on stdin and writes the answer on stdout; see
:mod:`radiomap.render.offscreen` for the protocol. Not meant to be run by hand.
"""
from __future__ import annotations

from .offscreen import child_main

__all__ = ["child_main"]

if __name__ == "__main__":
    child_main()
