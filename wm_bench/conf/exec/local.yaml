# Local worker processes (spawn), one thread each. workers: 0 runs in the calling process.
kind: local
workers: 2
