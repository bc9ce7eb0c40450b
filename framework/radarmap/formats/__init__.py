"""Readers and writers of radar log formats, shared by sources and the command line."""
