# Ray tasks on a local loopback-only cluster (started here unless one is already running).
kind: ray
workers: 2
object_store_mb: 200
