"""Behaviour cloning on chosen dataset mixes → vision-action policies (reserved for the BC issue; empty)."""
