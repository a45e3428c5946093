<!-- Keeps every type of the package's runtime assembly under IL2CPP's managed code stripping:
     Json.NET creates the models and their converters by reflection. Unity reads link.xml files
     under Assets/ and in embedded packages (Packages/); for a package installed from git or a
     registry, copy this file into Assets/ (the [Preserve] attributes in the code work either way). -->
<linker>
  <assembly fullname="Exoserve.Client" preserve="all"/>
</linker>
