"""Built-in scenes, installed as ``shprobe.scenes``."""
