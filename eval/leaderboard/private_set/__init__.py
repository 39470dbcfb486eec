"""What the scorer keeps private: withheld test labels and the answer keys that carry them.

:mod:`.release` cuts a labelled dataset into public datasets without the test labels (the private test
set among them): :mod:`.source` reads and checks its source, :mod:`.public_datasets` writes the public
datasets and :mod:`.cards` their cards, and :mod:`.leak_check` checks that nothing public reveals a
label. :mod:`.answer_key` writes and reads the keys that carry those labels.
"""
