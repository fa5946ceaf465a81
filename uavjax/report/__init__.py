"""Tables and figures from :mod:`uavjax.suite`'s metrics: ``report.md``, figures, tables, the matrix."""
from uavjax.report.document import REPORT, render_report
from uavjax.report.figures import FIGURES, SWEEP_FIGURES, condition_figures, sweep_figures
from uavjax.report.matrix import matrix_csv, matrix_markdown
from uavjax.report.tables import (cell, condition_tables, fmt, legend_note, load_paper_tables, row_order,
                                  summary_table, table_compare, table_single, training_table)

__all__ = ["FIGURES", "REPORT", "SWEEP_FIGURES", "cell", "condition_figures", "condition_tables", "fmt",
           "legend_note", "load_paper_tables", "matrix_csv", "matrix_markdown", "render_report", "row_order",
           "summary_table", "sweep_figures", "table_compare", "table_single", "training_table"]
