"""Layer 6: benchmark suites, executors (local, Ray), tables and charts."""
