"""Pure control laws: OCC, DC, MSSMC and the composite NDOB controller."""
