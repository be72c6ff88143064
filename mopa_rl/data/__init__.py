"""Demonstrations: MS-HAB-format readers, memory-mapped replay buffers, chunk sampling, normalization."""
