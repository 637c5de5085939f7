"""In-scene validation of a probe volume against the Embree reference."""
