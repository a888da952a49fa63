"""One router per concern: control, shots, live, health."""
