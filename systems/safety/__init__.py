"""Safety blocks (CBF safety filter, limits, watchdog, collision monitor): the navigation
and safety issue adds them here; nothing is exported yet."""

__all__: list[str] = []
