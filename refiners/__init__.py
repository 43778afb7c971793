"""Built-in refiners. Registered through the ``bench.refiners`` entry-point group."""
