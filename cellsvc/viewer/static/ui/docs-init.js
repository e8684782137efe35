// Swagger UI from the package's own files (swagger-ui-bundle), reading the app's schema.
window.ui = SwaggerUIBundle({ url: "/v1/openapi.json", dom_id: "#swagger-ui",
  deepLinking: true, presets: [SwaggerUIBundle.presets.apis] });
