"""Built-in generators. Registered through the ``bench.generators`` entry-point group."""
