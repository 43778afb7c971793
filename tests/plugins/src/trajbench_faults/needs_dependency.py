"""A generator module that imports a third-party package which is not installed."""

import trajbench_no_such_dependency  # noqa: F401
