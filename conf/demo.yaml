# `make demo` / `ngdata demo`: what the project can do so far, written under ${out}.
defaults:
  - demo_schema
  - _self_

out: outputs/demo

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
