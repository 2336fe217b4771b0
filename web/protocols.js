// hmcl dashboard, Protocols page (registers hmcl.pages.protocols).
"use strict";
