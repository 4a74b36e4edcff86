"""The soak: which healthy hours are flown, and every alarm on them counted as false."""
