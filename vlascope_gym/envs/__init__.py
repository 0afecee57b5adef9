"""The built-in LIBERO-Spatial scene on robosuite, and an adapter for a real LIBERO install."""
