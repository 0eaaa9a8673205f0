"""Training wing: the one loop (:mod:`.loop`) and its phases: collection (:mod:`.collection`), the
update and its CPU threads (:mod:`.update`), what each iteration measures (:mod:`.diagnostics`,
:mod:`.probe`), held-out evaluation and checkpoint scoring (:mod:`.heldout`), logs (:mod:`.logs`),
checkpoints (:mod:`.checkpoints`); a resumed run's config and state (:mod:`.resume`) and loading a
trained policy (:mod:`.policy`). Submodules are imported on use: this package imports nothing eagerly."""
