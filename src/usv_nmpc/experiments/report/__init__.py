"""The report: `html` (report.html from report.md), `tables` (Table 4.5 and shared table helpers), `captions`,
`plotting` (matplotlib set-up), `thesis_tables` (Tables 4.2/4.3), `readme_figures` (the README's PNGs)."""
