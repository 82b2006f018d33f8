"""The bad-input corpus: every broken or awkward input a user can hand robcompose, built in
code (see :mod:`badinputs.corpus`)."""
