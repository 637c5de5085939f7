"""shprobe's Warp kernels, installed as ``shprobe.kernels``.

One module per stage. ``@wp.func`` math is separate from the thin ``@wp.kernel``s that
load, call it and store. The host-side API in :mod:`shprobe` launches them.
"""
