"""The operator's web page of a cell (``skillcell web``): a bus client like ``skillcell remote``
serving the live state, the decisions, the GTN and the controls to a browser. The page's 3D view
is three.js 0.170.0 from the npm registry (``static/three.module.min.js``, ``OrbitControls.js``
and ``OBJLoader.js``, MIT, ``static/three.LICENSE``; the two add-ons import
``./three.module.min.js`` instead of ``three``, the only change), served from the package:
nothing comes from a CDN."""
