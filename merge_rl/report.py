"""``python -m merge_rl.report <sweep dir>``: the sweep report app (:mod:`merge_rl.evaluation.report`)."""

from merge_rl.evaluation.report import main

if __name__ == "__main__":
    main()
