"""The project's own errors, one leaf module so that every other module may raise them."""


class ConfigError(ValueError):
    """A configuration value is out of range; the message names the field."""


class TrainingError(RuntimeError):
    """Training cannot go on (e.g. repeated numerical faults); the message says what to do."""
