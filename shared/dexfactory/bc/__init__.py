"""Behaviour cloning: vision-action policies trained on chosen mixes of datasets, and their records."""
