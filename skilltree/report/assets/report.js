// The report's only script: tree tabs, expand / collapse, and decision paths shown on the tree.
// Without it the page still shows everything (every tree panel, nodes as rendered).
(function () {
  "use strict";

  function showPanel(group, id) {
    group.querySelectorAll("[role=tab]").forEach(function (tab) {
      tab.setAttribute("aria-selected", String(tab.dataset.tab === id));
    });
    document.querySelectorAll("[data-panel-group='" + group.dataset.tabs + "']").forEach(
      function (panel) { panel.hidden = panel.id !== id; });
  }

  function setOpen(root, open) {
    root.querySelectorAll("details").forEach(function (d) { d.open = open; });
  }

  function clearPath() {
    document.querySelectorAll("li.on-path").forEach(function (li) {
      li.classList.remove("on-path");
    });
  }

  function showPath(button) {
    var panel = document.getElementById(button.dataset.panel);
    if (!panel) { return; }
    var group = document.querySelector("[data-tabs='" + panel.dataset.panelGroup + "']");
    if (group) { showPanel(group, panel.id); }
    clearPath();
    var last = null;
    button.dataset.nodes.split(" ").forEach(function (id) {
      var li = panel.querySelector("li[data-node='" + id + "']");
      if (!li) { return; }
      li.classList.add("on-path");
      var d = li.querySelector(":scope > details");
      if (d) { d.open = true; }
      last = li;
    });
    if (last) { last.scrollIntoView({ block: "center", behavior: "smooth" }); }
  }

  document.querySelectorAll("[data-tabs]").forEach(function (group) {
    var selected = group.querySelector("[aria-selected=true]") || group.querySelector("[role=tab]");
    if (selected) { showPanel(group, selected.dataset.tab); }
  });

  document.addEventListener("click", function (event) {
    var target = event.target.closest("button");
    if (!target) { return; }
    if (target.dataset.tab) {
      showPanel(target.closest("[data-tabs]"), target.dataset.tab);
    } else if (target.dataset.action === "expand" || target.dataset.action === "collapse") {
      var panel = document.getElementById(target.dataset.panel);
      if (panel) { setOpen(panel, target.dataset.action === "expand"); }
    } else if (target.dataset.action === "path") {
      showPath(target);
    } else if (target.dataset.action === "clear-path") {
      clearPath();
    }
  });
})();
