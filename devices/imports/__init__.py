"""Frames from files other programs wrote: a vendor export (Tekscan ASCII), CSV frames."""
