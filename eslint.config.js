// eslint for klane app's page (src/klane/app/static): browser ES modules, every name imported explicitly, and no
// markup from a string: innerHTML is written only by util.js's setHtml, which takes html`...` results.
import js from "@eslint/js";
import globals from "globals";

export default [
  js.configs.recommended,
  {
    files: ["src/klane/app/static/**/*.js"],
    languageOptions: {
      ecmaVersion: 2022,
      sourceType: "module",
      globals: { ...globals.browser },
    },
    rules: {
      "no-unused-vars": ["error", { args: "none", caughtErrors: "none" }],
      "no-restricted-syntax": [
        "error",
        {
          selector: "AssignmentExpression[left.property.name=/^(innerHTML|outerHTML)$/]",
          message: "markup only through setHtml(el, html`...`) (util.js): every value escaped",
        },
        {
          selector: "CallExpression[callee.property.name=/^(insertAdjacentHTML|write|writeln)$/]",
          message: "markup only through setHtml(el, html`...`) (util.js): every value escaped",
        },
      ],
    },
  },
  {
    files: ["src/klane/app/static/util.js"],
    rules: { "no-restricted-syntax": "off" },  // setHtml itself
  },
];
