"""Offline data: the episode record, Minari I/O with validation, and window sampling."""
