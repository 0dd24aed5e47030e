"""The testing kit: small, seeded inputs and stand-ins that the test suite (and anyone testing code
built on scan2cad_jrd) imports, instead of helper modules put on ``sys.path``.

* :mod:`.shapes` — box-built CAD sources (a 6-part chair, a 3-part table).
* :mod:`.json_database` — a tiny source database in one JSON file, and its loader.
* :mod:`.pipeline` — small test stages (copy, stats, fake_retrieve, JSON-database export/report), their
  registry, a pipeline-file writer, ``.npy`` scan makers, a reader of every stage output.
* :mod:`.runlog` — the log the test stages append each run to (``$S2C_TEST_RUNLOG``).
* :mod:`.box_rooms` — synthetic box rooms and table tops with instance labels, rigid motions and views.
* :mod:`.pcd` — organised PCD files written by hand (ascii, binary, binary_compressed).
* :mod:`.photo_sets` — rendered photo sets of a textured room with their exact cameras.
* :mod:`.tiny_model` — a small, briefly trained JointModel standing in for the bundled model.
* :mod:`.broken_inputs` — byte mutations (truncate, flip, header edits) and the bad-input corpus.

Import the submodules themselves; this package imports none of them, so importing one does not load
the others' dependencies.
"""
