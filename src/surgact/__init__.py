"""surgact: real-time surgical activity recognition and prediction."""

# Registers the config resolvers before any config is composed, whatever entry point imports
# surgact: ``${surgact_surgical_task:<surgical task>,<field>}`` (classes and users per surgical
# task) and ``${surgact_whole_or_bounded:...}`` (a network setting per future).
from surgact import config as _config  # noqa: F401
from surgact.data import jigsaws_surgical_tasks as _jigsaws_surgical_tasks  # noqa: F401

__version__ = "0.1.0"
