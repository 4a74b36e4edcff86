"""What a person reads: the headline, the thesis's tables, the figures."""
