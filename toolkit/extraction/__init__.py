"""Labelling and viseme extraction.

* :mod:`.labelling` — automatic viseme instants from PC curves, beats and the prompt;
* :mod:`.textgrid` — Praat TextGrid export / import of labels (manual correction);
* :mod:`.library` — Types 0–4 extraction into a :class:`~.library.VisemeLibrary`, JSON export;
* :mod:`.targets` — centres, ranges and acceleration bounds for any viseme sequence, with the
  paper's word rules (Section 5);
* :mod:`.spelling` — plain Mexican-Spanish spelling to visemes.

See ``docs/labelling-and-extraction.md`` and ``docs/library-schema.md``.
"""
