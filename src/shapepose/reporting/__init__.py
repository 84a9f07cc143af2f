"""The report: the paper's published numbers, our tables and figures, and the README's results."""
