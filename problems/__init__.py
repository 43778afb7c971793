"""Built-in problems. Registered through the ``bench.problems`` entry-point group."""
