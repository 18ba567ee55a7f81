"""One module per ``simify`` sub-command (or small family of them), each with ``add_parser``."""
