"""Floor 7, one command's work start to end: a training run (`training`, its host loop
`runner`), an evaluation (`evaluation`, its options), the ablation suite, the demo, the
report, the results records and the map statistics. Only `cli` sits above."""
