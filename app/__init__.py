"""What a person sees and hears: the PySide6 + VTK window, panels, audio, and the command line."""
