"""Records out of trackexp: MATLAB, tidy CSV and Parquet (`app.export.formats`), and the
data dictionary DATA.md (`app.export.datadict`)."""
