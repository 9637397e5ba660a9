"""The study in one command (``python study.py study=demo|paper``): cells, their commands, the run
and its projection. docs/study.md."""
