"""Training wing: the one loop (:mod:`.loop`), its collectors (:mod:`.collection`), what each
iteration measures (:mod:`.diagnostics`), checkpoints (:mod:`.checkpoints`) and loading a trained
policy (:mod:`.policy`). Submodules are imported on use: this package imports nothing eagerly."""
