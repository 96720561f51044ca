"""surgact: real-time surgical activity recognition and prediction."""

# Registers the ``${surgact_surgical_task:<surgical task>,<field>}`` config resolver (classes and
# users per surgical task) before any config is composed, whatever entry point imports surgact.
from surgact.data import jigsaws_surgical_tasks as _jigsaws_surgical_tasks  # noqa: F401

__version__ = "0.1.0"
