"""The window's three modes, each a Logic (Qt-free: ``training``, ``monitor``, ``review``) and a
panel that only binds to it (``*_panel``), as in 3D Slicer's scripted modules.

To add a control to a mode: its action in the mode's Logic, its widget in the
mode's panel. A setting of a mode: a ``Parameter`` with ``group`` the mode's name
(``app.parameters``); the panel shows it.
"""
