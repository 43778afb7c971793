"""Deliberately faulty trajbench plugins (tests only): every class misbehaves in one way."""
