"""Command-line tools: reports, the closed-loop demo and its process harness."""
