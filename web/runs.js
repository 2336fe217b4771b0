// hmcl dashboard, Runs page (registers hmcl.pages.runs).
"use strict";
