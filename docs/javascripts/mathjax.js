// MathJax 3 configuration, read by the MathJax script loaded after this one.
//
// Markdown pages: pymdownx.arithmatex (generic mode) wraps every formula in an
// `.arithmatex` element with \( \) or \[ \] delimiters, and only those are typeset.
// Notebook pages (mkdocs-jupyter, content inside `.jupyter-wrapper`): the Markdown
// cells keep their $ and $$ delimiters, so the whole page is typeset with those too
// (code cells and outputs in <pre>/<code> are skipped, as always).
(function () {
  var notebook = document.querySelector(".jupyter-wrapper") !== null;
  window.MathJax = {
    tex: {
      inlineMath: notebook ? [["$", "$"], ["\\(", "\\)"]] : [["\\(", "\\)"]],
      displayMath: notebook ? [["$$", "$$"], ["\\[", "\\]"]] : [["\\[", "\\]"]],
      processEscapes: true,
      processEnvironments: true,
    },
    options: notebook ? {} : {
      ignoreHtmlClass: ".*|",
      processHtmlClass: "arithmatex",
    },
  };
})();

// With mkdocs-material's instant navigation a page changes without a reload:
// typeset the new content.
if (typeof document$ !== "undefined") {
  document$.subscribe(function () {
    if (window.MathJax && window.MathJax.typesetPromise) {
      MathJax.startup.output.clearCache();
      MathJax.typesetClear();
      MathJax.texReset();
      MathJax.typesetPromise();
    }
  });
}
