"""Problem-file sections owned by feature modules; each module here exports ``SECTIONS = {path: dataclass}``."""
