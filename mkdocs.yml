# The documentation site: `make docs` serves it on 127.0.0.1:8000; `make test` builds it with
# --strict (no broken link, no missing page). docs/gen_reference.py writes docs/reference/gen/
# from the code first (the command line, the cell and station files, the session channels).
site_name: hrc-cell
site_description: The runtime of a human-robot collaborative cell that learns its safety slowdowns and schedules around them
docs_dir: docs
site_dir: site
dev_addr: 127.0.0.1:8000
exclude_docs: |
  *.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Commissioning a new cell: guides/commissioning.md
      - Replaying a session: guides/replay.md
      - Reading the model check: guides/model-check.md
      - Generated scenarios: guides/scenarios-generate.md
      - Evaluating on recorded data: guides/evaluate-data.md
      - Trials on the cell: guides/trial.md
      - Running on a cluster: guides/cluster.md
  - Concepts:
      - The model: concepts/model.md
      - The schedulers: concepts/schedulers.md
      - The oracle: concepts/oracle.md
      - Safety-agnostic: concepts/safety.md
      - Continuous learning: concepts/continuous-learning.md
      - Real time on the cell PC: concepts/real-time.md
      - The packaged cells: concepts/scenarios.md
      - The backends: concepts/backends.md
  - Reference:
      - Command line: reference/gen/cli.md
      - The cell file: reference/gen/cell-file.md
      - The station file: reference/gen/station-file.md
      - Session channels: reference/gen/channels.md
      - Files: reference/files.md
      - Dependencies: reference/dependencies.md
  - Results:
      - results/index.md
      - The scenario suite: results/suite.md
      - Generalization (generated cells): results/generalization.md
      - Inputs and targets: results/ablation.md
      - The paper's tables: results/paper.md
      - The spread over trainings: results/spread.md
      - Adaptation: results/adaptation.md
      - Model check: results/model-check.md
      - Speed and sessions: results/speed.md
      - Real time and soak: results/real-time.md
