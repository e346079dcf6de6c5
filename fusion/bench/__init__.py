"""The benchmark suite behind ``semfuse bench`` and ``make bench``: accuracy and robustness
tables (accuracy), real data (real), speed and scaling (speed), report writing (report)."""
