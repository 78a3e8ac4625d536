"""Command-line scripts (benchmarks, reproduction, leaderboard); each exposes ``main(argv=None)``."""
